"""The ``lbl`` command line: thin click commands over the library."""
