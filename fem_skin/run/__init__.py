"""Running a scene: ``scene`` (the TOML file, validated), ``simulation`` (build the effects, the
frame loop), ``durable`` (a run into its folder, checkpoints, resume), ``renders`` (PNG frames)."""
