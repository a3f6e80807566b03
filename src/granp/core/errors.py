"""The one exception type users see: the CLI prints its message on one line and exits 2."""


class GranpError(Exception):
    """Bad input or a failed precondition, with a message naming the file, row/column and problem."""
