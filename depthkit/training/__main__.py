"""`python -m depthkit.training CONFIG.yaml [--resume]`: `depthkit train` without the console script (for torchrun).

It runs as `depthkit train ARGS`, so a mistake is one line and its exit code, as for `depthkit train` (the bare
train command printed click's usage block, "Error: No such option", and had no -q/-v).
"""

if __name__ == "__main__":  # pragma: no cover - not in a spawned worker, which imports this module as __mp_main__
    import sys

    from depthkit.cli.main import main

    main(["train", *sys.argv[1:]], prog_name="depthkit")
