"""Scene stages: one module per stage, each with SCHEMA, validate(scene) and run(...)."""
