"""Generate the message tables of docs/protocol.md from the message declarations.

``python -m protocol.docgen`` prints them, ``--write`` puts them into docs/protocol.md;
a test checks docs/protocol.md contains exactly this text between the
``<!-- messages:begin -->`` / ``end`` markers.
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

from protocol.messages import message_types, schema_table

BEGIN, END = "<!-- messages:begin -->", "<!-- messages:end -->"


def message_tables() -> str:
    parts = []
    for tag, cls in message_types().items():
        doc = " ".join(inspect.getdoc(cls).split()) if cls.__doc__ else ""
        rows = "\n".join(f"| `{name}` | {tp} |" for name, tp in schema_table(cls))
        parts.append(
            f"### `{tag}` — {cls.__name__}\n\n{doc}\n\n| field | type |\n|---|---|\n{rows}\n"
        )
    return "\n".join(parts)


def write(path: Path = Path("docs/protocol.md")) -> None:
    text = path.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    path.write_text(text[:start] + f"{BEGIN}\n{message_tables()}{END}" + text[end:])


if __name__ == "__main__":
    if "--write" in sys.argv[1:]:
        write()
    else:
        print(f"{BEGIN}\n{message_tables()}{END}")
