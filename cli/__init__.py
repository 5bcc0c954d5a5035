"""Command-line interface of drvid: click commands that parse, call the library, print."""
