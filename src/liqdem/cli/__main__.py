"""``python -m liqdem.cli``: the ``liqdem`` command."""

from liqdem.cli import main

if __name__ == "__main__":  # pragma: no cover
    main()
