"""Validation of a policy or a baseline: simulate and measure the response, and compare a trained policy with the classical baseline."""
