"""Command line: one module per subcommand (cantools style), each with ``add_parser`` and ``main``."""
