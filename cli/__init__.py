"""The `depthkit` command line (installed as `depthkit.cli`). Nothing imports it."""
