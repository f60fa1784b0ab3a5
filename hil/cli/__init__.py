"""The command line: thin modules that parse arguments, build objects and call the library.

Each subcommand is its own module with ``add_subparser(subparsers)`` (cantools' layout), listed in
:data:`hil.cli.main.SUBCOMMANDS`; a broken subcommand cannot break the others.
"""
