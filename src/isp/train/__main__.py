"""``python -m isp.train ...`` = ``isp train ...`` (the form ``torchrun -m isp.train`` launches)."""

import sys

from isp.cli import main

if __name__ == "__main__":  # simulator workers (spawn) re-import this module: they must not train
    sys.exit(main(["train", *sys.argv[1:]]))
