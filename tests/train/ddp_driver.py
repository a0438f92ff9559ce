"""Run by torchrun in the DDP test: ``isp train`` arguments in, each rank's final weights out.

Usage: ddp_driver.py OUT_DIR [isp train arguments]; writes OUT_DIR/rank<R>.safetensors.
"""

import argparse
import os
import sys
from pathlib import Path

import safetensors.torch
import trainhelpers  # noqa: F401  (registers tiny_diffusion)

from isp.train.cli_train import add_arguments, config_from_args
from isp.train.trainer import Trainer


def main() -> None:
    out = Path(sys.argv[1])
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config, run_dir, resume = config_from_args(parser.parse_args(sys.argv[2:]))
    trainer = Trainer(config, run_dir, resume=resume)
    trainer.run()
    state = {k: v.detach().cpu().contiguous() for k, v in trainer.policy.state_dict().items()}
    safetensors.torch.save_file(state, str(out / f"rank{os.environ['RANK']}.safetensors"))


if __name__ == "__main__":  # simulator workers (spawn) re-import the main module
    main()
