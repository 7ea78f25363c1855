"""``python -m ltmvo.shipped``: see :mod:`ltmvo.shipped.build`."""

from ltmvo.shipped.build import main

if __name__ == "__main__":
    main()
