"""Outputs that appear only when complete: written under a name beside the final one, then renamed to it,
so that an interrupted tool leaves nothing that reads as finished, and never over an existing output."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

PARTIAL = ".partial"


def partial_path(path: Path) -> Path:
    """Where ``path`` is written until it is complete: ``<stem>.partial<suffix>`` beside it (the suffix
    kept, for the writers that choose the format by it: run_0001.partial.mcap, fig1.partial.png)."""
    return path.with_name(f"{path.stem}{PARTIAL}{path.suffix}")


def publish(aside: Path, path: Path) -> None:
    """Rename the finished ``aside`` to ``path``; FileExistsError if something took ``path`` meanwhile."""
    if aside.is_dir():
        if path.exists():
            raise FileExistsError(f"{path} exists: not replaced")
        os.rename(aside, path)             # an empty directory at path would be replaced: checked above
    else:
        os.link(aside, path)               # fails on an existing path, unlike a rename
        os.unlink(aside)


def refuse_existing(path: Path) -> None:
    """FileExistsError for an output that is already there (a file, or a directory holding anything)."""
    if path.is_file() or path.is_symlink() or (path.is_dir() and any(path.iterdir())):
        raise FileExistsError(f"{path} exists: an output is never overwritten")


@contextlib.contextmanager
def written_aside(path: Path, replace: bool = False) -> Iterator[Path]:
    """``with written_aside(p) as tmp: write tmp`` makes ``p`` appear only once the block has finished.
    A failed block removes ``tmp``. ``replace``: the output may replace an older one of the same name
    (a tool's own summary); otherwise an existing ``p`` is refused before anything is written."""
    path = Path(path)
    if not replace:
        refuse_existing(path)
    aside = partial_path(path)
    try:
        yield aside
    except BaseException:
        if aside.is_dir():
            shutil.rmtree(aside, ignore_errors=True)
        else:
            aside.unlink(missing_ok=True)
        raise
    if replace:
        os.replace(aside, path)
    else:
        publish(aside, path)


def write_text_aside(path: Path, text: str, replace: bool = True) -> None:
    """Write ``path`` whole or not at all."""
    with written_aside(Path(path), replace=replace) as aside:
        aside.write_text(text, encoding="utf-8")


def save_figure(fig, path: Path, **savefig_options) -> Path:
    """A matplotlib figure saved whole or not at all (the format from the final name's suffix)."""
    path = Path(path)
    with written_aside(path, replace=True) as aside:
        fig.savefig(aside, format=path.suffix.lstrip(".") or None, **savefig_options)
    return path
