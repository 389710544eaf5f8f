# Charter: the stub's own error type (it shares nothing with companion): bad input is one
# line naming the key path, exit code 2.
"""Errors of the SITL stub."""


class StubConfigError(Exception):
    """Bad scenario or command line: printed as one line, exit code 2."""

    exit_code = 2

    def __init__(self, key_path: str, problem: str, value: object = None, has_value=False):
        self.key_path, self.problem, self.value = key_path, problem, value
        text = f"{key_path}: {problem}"
        if has_value:
            text += f", got {value!r}" if isinstance(value, str) else f", got {value}"
        super().__init__(text)
