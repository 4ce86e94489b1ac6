"""The `dexlab` command: a thin layer over the client library and the services."""
