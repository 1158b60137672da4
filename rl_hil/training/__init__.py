"""Training workflow: the trainer loop, the Episode Manager log and figure, checkpoints."""
