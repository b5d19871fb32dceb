"""Core runtime: env API and wrappers, spaces, registries, config, runner, checkpoints."""
