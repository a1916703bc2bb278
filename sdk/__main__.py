"""``python -m catfree3d``: the ``catfree3d`` command line."""

from catfree3d.cli import main

if __name__ == "__main__":
    main()
