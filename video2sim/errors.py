"""User-facing errors: one line that names the fix. The CLI prints them without a traceback."""


class UserError(Exception):
    """Bad input or a failed precondition the user can fix; the message says how."""
