"""The reproduction's stages, a module each: record, train, validate, evaluate, report. Each reads and writes the
run's folder through a ``Workspace``; ``experiments.reproduce`` orders their steps into one plan."""
