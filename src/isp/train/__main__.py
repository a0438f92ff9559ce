"""``python -m isp.train ...`` = ``isp train ...`` (the form ``torchrun -m isp.train`` launches)."""

import sys

from isp.cli import main

sys.exit(main(["train", *sys.argv[1:]]))
