"""Sim-to-real from logged runs: identification of the rig, fine-tuning (offline TD3+BC, or in the identified simulation), and replay of a candidate on the logs."""
