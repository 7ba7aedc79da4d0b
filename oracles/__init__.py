"""What the tests and studies check against and the code did not write: closed forms of every
constitutive model (``closed_forms``), imported by tests and studies alike."""
