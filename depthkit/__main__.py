"""`python -m depthkit ARGS`: the `depthkit` command line, as the console script runs it (was "No module named
depthkit.__main__; 'depthkit' is a package and cannot be directly executed")."""

if __name__ == "__main__":  # not in a spawned worker, which imports this module as __mp_main__
    from depthkit.cli.main import main

    main(prog_name="depthkit")
