"""The one exception type that means "the user's input is wrong" across all advo packages."""


class InputError(ValueError):
    """Bad input: a missing or malformed file, a wrong shape, NaN, an empty sequence.

    The message is a single line that names the offending file (and line, where there is one) and the
    problem. The CLI prints it as ``advo: error: <message>`` and exits with status 2, no traceback.
    """
