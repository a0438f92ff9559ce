"""Training and evaluation workflow: trainer, checkpoints, resume, logging, distributed, reports."""
