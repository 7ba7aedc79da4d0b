"""Running a scene: ``scene`` (the TOML file, validated), ``simulation`` (build the effects, the
frame loop), ``durable`` (a run into its folder, checkpoints, resume), ``renders`` (PNG frames),
``interrupt`` (a signal as an exception, light enough for the command line to import first),
``hold`` (test support: a run held at a named point until a test releases it)."""
