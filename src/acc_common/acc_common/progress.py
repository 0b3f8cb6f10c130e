"""Progress bars of the command-line tools (tqdm), in one style: on standard error, only on a
terminal (nothing in a pipe, a log or CI), never with ``--quiet``, gone once the work is done so
the tool's own summary stands alone."""

from __future__ import annotations

import sys
from typing import Any


def shown(quiet: bool = False) -> bool:
    """Whether a bar is shown: on a terminal and not quiet."""
    return not quiet and sys.stderr.isatty()


def bar(total: float, desc: str, unit: str, quiet: bool = False, fmt: str | None = None) -> Any:
    """A tqdm bar (disabled where :func:`shown` says no)."""
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, disable=not shown(quiet), leave=False,
                dynamic_ncols=True, file=sys.stderr, bar_format=fmt)


def seconds_bar(total_s: float, desc: str, quiet: bool = False, unit: str = 's') -> Any:
    """A bar over a recording's or a drive's seconds (``update_to`` with the time reached;
    ``unit`` 's sim' for a drive's sim time)."""
    return _Seconds(total_s, desc, quiet, unit)


class _Seconds:
    def __init__(self, total_s: float, desc: str, quiet: bool, unit: str) -> None:
        self._bar = bar(round(max(total_s, 0.0), 2), desc, unit, quiet,
                        f'{{desc}} {{n:.1f}}/{{total:.1f}} {unit} |{{bar}}| '
                        '[{elapsed}<{remaining}]')

    def update_to(self, t_s: float) -> None:
        if not self._bar.disable and t_s > self._bar.n:
            self._bar.update(round(min(t_s, self._bar.total) - self._bar.n, 2))

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> '_Seconds':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
