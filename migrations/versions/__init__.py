"""Hand-written revisions, oldest first (``0001_initial``, ``0002_strings_dictionary``, ...)."""
