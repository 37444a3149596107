"""One validation path for every input: errors that name the file, line, field and the rule broken."""

from __future__ import annotations


class InputError(ValueError):
    """A user mistake in an input file or message, rendered as one clear line.

    ``source`` is a file name or a link/topic name; ``line`` is 1-based (None when it does not apply);
    ``field`` is the column, key or message field; ``rule`` says what is wrong in plain words.

    A plain exception class (not a frozen dataclass): the interpreter and ``contextlib`` assign
    ``__traceback__`` and ``__context__`` on raised exceptions, which a frozen instance would refuse.
    """

    def __init__(self, source: str, line: int | None, field: str | None, rule: str) -> None:
        super().__init__(source, line, field, rule)
        self.source = source
        self.line = line
        self.field = field
        self.rule = rule

    def __str__(self) -> str:
        where = self.source
        if self.line is not None:
            where += f":{self.line}"
        if self.field:
            where += f": field '{self.field}'"
        return f"{where}: {self.rule}"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, InputError):
            return NotImplemented
        return self.args == other.args

    def __hash__(self) -> int:
        return hash(self.args)
