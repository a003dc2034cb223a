"""Built-in stage plugins (installed as `depthkit.plugins`), one sub-package per stage kind."""
