"""``fem-skin bench``: fem_skin against plain dolfinx on the same problem (``plain_dolfinx``), the
skin's frame cost and rank scaling (``bench``); JSON + PNG with the machine load recorded."""
