"""One validation path for every input: errors that name the file, line, field and the rule broken."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class InputError(ValueError):
    """A user mistake in an input file or message, rendered as one clear line.

    ``source`` is a file name or a link/topic name; ``line`` is 1-based (None when it does not apply);
    ``field`` is the column, key or message field; ``rule`` says what is wrong in plain words.
    """

    source: str
    line: int | None
    field: str | None
    rule: str

    def __str__(self) -> str:
        where = self.source
        if self.line is not None:
            where += f":{self.line}"
        if self.field:
            where += f": field '{self.field}'"
        return f"{where}: {self.rule}"
