from hil.cli.main import entry

entry()
