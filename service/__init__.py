"""The applications on top: the daemon, the CLI (`graspd`, `graspctl`), evaluation, benchmarks."""
