"""The one exception type that reaches a user as a single line (CLI exit code 2)."""


class DrakeUsError(Exception):
    """Bad input or an impossible request, stated so that the user can fix it.

    Every stage raises this (never a bare ValueError/RuntimeError) for input it refuses: empty or
    NaN clouds, missing joints, corrupt files, a lost vessel, an unknown scenario. The CLI prints
    ``drake-us: error: <message>`` and exits with code 2; no robot motion follows.
    """
