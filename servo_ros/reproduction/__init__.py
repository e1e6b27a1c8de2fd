"""Paper-by-paper reproduction: each printed number beside the code's value."""
