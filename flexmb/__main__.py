"""``python -m flexmb``: the command line (:mod:`flexmb.cli`), as the ``flexmb`` script."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
