"""Scene keys → subsystems: one adapter module per ``[effects.NAME]`` key, found by its file name
(``registry``), each an ``Effect`` (``base``: the contract and its hooks) built with the typed
``BuildContext`` (``context``). An adapter adds its energies to the problem and drives its
subsystem (``fem_skin.sliding``, ``fem_skin.muscle``, ``fem_skin.contact``) around each solve;
only the effects a scene names are imported and built."""
