"""One module per ``vo-env`` sub-command, each with ``main(argv) -> int`` (its exit status)."""
