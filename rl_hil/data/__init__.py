"""Logged loop data: topic conventions, bags of the loop, transitions rebuilt from them."""
