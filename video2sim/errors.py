"""User-facing errors: one line that names the fix. The CLI prints them without a traceback."""


class UserError(Exception):
    """Bad input or a failed precondition the user can fix; the message says how."""


def read_json(path, fix: str):
    """Parse the JSON file ``path``; a malformed file is a UserError that names ``fix``."""
    import json
    from pathlib import Path

    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno}): {fix}") from None
