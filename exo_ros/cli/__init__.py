"""Command-line tools (the only modules, with the nodes, that print)."""
