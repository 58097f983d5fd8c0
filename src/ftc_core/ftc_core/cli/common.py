"""What the console tools share: loading a parameter file with a one-line error, --set overrides, JSON
output, the checks of command-line values (argparse `type=` functions, one-line errors) and run
directories that never overwrite another run. Light on purpose (no numba, no recording or analysis
modules): a tool builds its parser and checks its arguments with this module alone."""

from __future__ import annotations

import argparse
import contextlib
import errno
import functools
import itertools
import json
import math
import os
import shutil
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import yaml

from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_RUN_FAILED
from ftc_core.parameters.safe_yaml import describe_yaml_error, load_bounded
from ftc_core.parameters.schema import ParameterError, parse_yaml
from ftc_core.recording.aside import refuse_existing, write_text_aside

if TYPE_CHECKING:   # the loader is in the scheme, which loads numba: imported where a file is loaded
    from ftc_core.scheme.parameter_set import ParameterSet


def load_or_exit(path: str, prog: str, **overrides) -> ParameterSet:
    from ftc_core.scheme.parameter_set import load_parameter_file
    try:
        params = load_parameter_file(path)
        return params.with_overrides(**overrides) if overrides else params
    except ParameterError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None


def write_json(path: str | None, document: dict, force: bool = False) -> None:
    """`document` as JSON at `path` (written aside, renamed); an existing file only with `force`."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_text_aside(Path(path), json.dumps(document, indent=2, allow_nan=False) + "\n", replace=force)


def apply_settings(params: ParameterSet, assignments: Sequence[str]) -> ParameterSet:
    """--set NAME=VALUE (or NODE.NAME=VALUE), the value in YAML (kappa=[16.7, 4.9, 2.8, 0.15])."""
    for item in assignments:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParameterError(f"--set {item!r}: expected NAME=VALUE")
        node, _, name = name.strip().rpartition(".")
        params = params.with_overrides(node or None, **{name: parse_yaml(value)})
    return params


# --- command-line values, checked before anything starts ------------------------------------------

class ArgumentParser(argparse.ArgumentParser):
    """argparse with a bad value reported in one line ('prog: error: argument --x: reason'), exit 2."""

    def error(self, message: str):
        print(f"{self.prog}: error: {' '.join(message.split())}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _number(kind: type, what: str, allow_zero: bool):
    """An argparse type: `kind` parsed from the text, finite, > 0 (or >= 0 with `allow_zero`)."""
    bound = ">= 0" if allow_zero else "> 0"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not (math.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
            raise argparse.ArgumentTypeError(f"must be {'a finite number' if kind is float else 'an integer'} "
                                             f"{bound}, got {text!r}")
        return value

    return parse


positive_float = _number(float, "a number", allow_zero=False)
non_negative_float = _number(float, "a number", allow_zero=True)
positive_int = _number(int, "an integer", allow_zero=False)
non_negative_int = _number(int, "an integer", allow_zero=True)


def domain_id(text: str) -> int:
    value = non_negative_int(text)
    if value > 232:
        raise argparse.ArgumentTypeError(f"a ROS_DOMAIN_ID is 0..232, got {text!r}")
    return value


def false_alarm_rate_type(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(f"expected a rate in [0, 1), e.g. 0.01, got {text!r}")
    return value


DEFAULT_WINDOWS = "0.25,0.5,1,2"


def parse_windows(text: str) -> list[float]:
    try:
        windows = [float(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--windows: expected numbers separated by commas, got {text!r}") from None
    if not windows or any(not (w > 0 and math.isfinite(w)) for w in windows):
        raise argparse.ArgumentTypeError(f"--windows: positive window lengths in seconds, got {text!r}")
    return windows


def parse_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in seconds, got {text!r}") from None
    if not (0 <= lo <= hi < math.inf):
        raise argparse.ArgumentTypeError(f"expected finite 0 <= LO <= HI, got {text!r}")
    return lo, hi


def existing_file(text: str) -> str:
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory, expected a file")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text} does not exist")
    return text


def yaml_file(text: str) -> str:
    """An existing file that parses as YAML."""
    existing_file(text)
    try:
        load_bounded(Path(text).read_text(), ros=True)
    except (OSError, UnicodeDecodeError) as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot read it ({exc.__class__.__name__})") from None
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f"{text} is not YAML that can be read: {describe_yaml_error(exc)}") from None
    return text


def existing_path(text: str) -> str:
    if not Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text} does not exist")
    return text


def existing_directory(text: str) -> str:
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, expected a directory")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} does not exist")
    return text


NAME_MAX, PATH_MAX = 255, 4096          # Linux: bytes of one name, of a whole path


def writable_path(text: str) -> Path:
    """A path this process can create or write, checked before any work: any name Linux allows (spaces,
    quotes, '#', ':', non-ASCII letters...), but not one too long, below a file, a dangling symbolic link,
    or in a directory it may not write. ArgumentTypeError (one line) otherwise."""
    if not text or "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not a path")
    encoded = os.fsencode(text)
    if len(encoded) >= PATH_MAX:
        raise argparse.ArgumentTypeError(f"the path is {len(encoded):,} bytes long, more than Linux allows ({PATH_MAX - 1})")
    long = next((part for part in encoded.split(b"/") if len(part) > NAME_MAX), None)
    if long is not None:
        raise argparse.ArgumentTypeError(f"a name in {text[:60]!r}... is {len(long)} bytes long, more than Linux "
                                         f"allows ({NAME_MAX})")
    path = Path(text)
    if path.is_symlink() and not path.exists():
        raise argparse.ArgumentTypeError(f"{text} is a symbolic link to nothing ({os.readlink(path)})")
    existing = path if path.exists() else next((p for p in path.absolute().parents if p.exists()), Path("/"))
    if not existing.is_dir() and existing != path:
        raise argparse.ArgumentTypeError(f"{text}: {existing} is a file, not a directory")
    target = existing if existing.is_dir() else existing.parent
    if not os.access(target, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text}: {target} is not writable by this user")
    return path


def output_directory(text: str) -> str:
    """A directory to write into: not an existing file (it may exist, or be made)."""
    path = writable_path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, expected a directory")
    return text


def new_run_directory(text: str) -> str:
    """A run directory that does not hold anything yet (a run never overwrites another)."""
    output_directory(text)
    path = Path(text)
    if path.is_dir() and any(path.iterdir()):
        raise argparse.ArgumentTypeError(f"{text} already holds files: a run never overwrites another, "
                                         f"give a new directory")
    return text


def output_file(text: str) -> str:
    """A file to write: not an existing directory."""
    if writable_path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory, expected a file")
    return text


# --- run directories, written without overwriting anything ----------------------------------------

def make_run_directory(out: str | None, stem: str, prog: str) -> Path:
    """`out` (checked empty by new_run_directory), or runs/<stem> made exclusively: runs/<stem>-2, -3, ...
    when another run already took it (two launches in the same second)."""
    if out is not None:
        path = Path(out)
        try:
            path.mkdir(parents=True)
        except FileExistsError:
            try:
                new_run_directory(out)         # still empty: no other run took it since the check
            except argparse.ArgumentTypeError as exc:
                print(f"{prog}: error: argument --out: {exc}", file=sys.stderr)
                raise SystemExit(EXIT_BAD_INPUT) from None
        return path
    Path("runs").mkdir(exist_ok=True)
    for n in itertools.count(1):
        path = Path("runs") / (stem if n == 1 else f"{stem}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise AssertionError("unreachable")


def undone_on_failure(work: Callable[[], int], directories: Sequence[Path] = (), outputs: Sequence[Path] = ()) -> int:
    """work()'s exit code; when it fails (a code other than 0, or an exception: SystemExit and Ctrl-C too), the
    `outputs` it wrote are removed (files or bag directories: paths refused up front when they existed), and so
    is each of `directories` (and its parents) that did not exist before and is empty now: a failed run leaves
    nothing it made behind, but what it kept on purpose (a directory holding bags) stays."""
    made = []
    for directory in map(Path, directories):
        made.extend(p for p in (directory, *directory.parents) if not p.exists() and p not in made)
    failed = True
    try:
        code = work()
        failed = code != 0
        return code
    except SystemExit as exc:
        failed = exc.code not in (0, None)
        raise
    finally:
        if failed:
            for path in map(Path, outputs):
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path, ignore_errors=True)
                elif path.exists() or path.is_symlink():
                    path.unlink(missing_ok=True)
            for directory in sorted(made, key=lambda p: len(p.parts), reverse=True):
                with contextlib.suppress(OSError):       # not empty, or not ours to remove after all
                    directory.rmdir()


def add_force_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--force", action="store_true",
                    help="replace outputs that already exist (default: refuse them before doing anything)")


def refuse_existing_outputs(prog: str, *paths: Path | str | None, force: bool = False) -> None:
    """One line and exit 2 when one of a tool's outputs is already there (unless `force`), before anything
    is written; None (an option not given) is skipped."""
    if force:
        return
    for path in filter(None, paths):
        try:
            refuse_existing(Path(path))
        except FileExistsError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            raise SystemExit(EXIT_BAD_INPUT) from None


def add_incomplete_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--allow-incomplete", action="store_true",
                    help="go on with a recording that does not hold its whole run (interrupted, cut short, damaged "
                         "chunks), with a warning naming it and the steps it has (default: refuse it)")


def add_allow_model_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--allow-model", action="append", default=[], metavar="MODULE",
                    help="a plug-in model (module, module:Class or entry point name) the recordings may name; "
                         "it is imported, so name only code you trust (default: built-in models only)")


def allow_models(names: Sequence[str]) -> None:
    """The --allow-model names, vouched for by the user (after parsing: the scheme is not light)."""
    if names:
        from ftc_core.scheme.models import allow_model
        for name in names:
            allow_model(name)


def one_line_warnings(prog: str) -> None:
    """Warnings (a truncated bag, dropped steps) as one line naming the file, on stderr."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{prog}: warning: {message}", file=sys.stderr)
    warnings.showwarning = show


@contextlib.contextmanager
def warnings_if_it_succeeds():
    """The warnings of the block shown only when it ends without an exception: a refusal stays one line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    for w in caught:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)


FULL = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "the file size limit was reached"}


def disk_full_is_one_line(prog: str):
    """A decorator of a tool's main(argv): an OSError ENOSPC (the disk filled while writing) or EFBIG (the
    file size limit) becomes one line and exit 4 instead of a traceback."""
    def wrap(main):
        @functools.wraps(main)
        def guarded(argv=None) -> int:
            try:
                return main(argv)
            except OSError as exc:
                if exc.errno not in FULL:
                    raise
                print(f"{prog}: error: {FULL[exc.errno]} while writing {exc.filename or 'output'}", file=sys.stderr)
                return EXIT_RUN_FAILED
        return guarded
    return wrap


def refuse_runs_shorter_than_a_step(prog: str, duration: float, dt: float) -> None:
    """One line and exit 2 for a run of no step at all (duration < dt): nothing would be simulated,
    recorded or summarised."""
    if duration < dt * (1 - 1e-9):
        print(f"{prog}: error: duration {duration:g} s is shorter than one step (dt = {dt:g} s): "
              f"there would be nothing to run", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def limits_are_one_line(prog: str):
    """A decorator of a tool's main(argv): disk_full_is_one_line, and a MemoryError one line too: exit 2 when
    it was raised before the work (a run refused up front with the memory it would need), else exit 4."""
    def wrap(main):
        guarded_disk = disk_full_is_one_line(prog)(main)

        @functools.wraps(main)
        def guarded(argv=None) -> int:
            try:
                return guarded_disk(argv)
            except MemoryError as exc:
                up_front = bool(getattr(exc, "up_front", False))
                print(f"{prog}: error: {exc or 'out of memory'}", file=sys.stderr)
                return EXIT_BAD_INPUT if up_front else EXIT_RUN_FAILED
        return guarded
    return wrap
