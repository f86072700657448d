"""One module per CLI command (``main(argv) -> int``) and the dispatcher :mod:`.cli`."""
