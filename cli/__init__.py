"""The ``mocapfit`` command line: thin wrappers over the core and the formats."""
