"""Progress bars: tqdm on stderr, shown only when asked and stderr is a terminal (so logs and tests stay clean)."""

from __future__ import annotations

import sys


def bar(iterable, desc: str, unit: str, enabled: bool = True, total: int | None = None):
    """`iterable` with a bar; `enabled=False` (a command's --quiet) or a non-terminal stderr turns it off."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, unit=unit, total=total, file=sys.stderr, leave=False,
                disable=None if enabled else True, dynamic_ncols=True)  # fmt: skip


def say(line: str) -> None:
    """A line on stdout that does not tear an active bar."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stdout)
