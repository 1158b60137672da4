"""Hardware abstraction layer (filled in below)."""
