"""``python -m rc_verifier.replay BAG [options]``: the same as ``rc-verifier replay BAG [options]``."""

from __future__ import annotations

import sys

from rc_verifier.cli import main

if __name__ == "__main__":
    sys.exit(main(["replay", *sys.argv[1:]]))
