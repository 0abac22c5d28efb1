"""Visual whole-body shape control for serial modular soft robots."""
