"""Shared command-line plumbing: one-line errors, atomic outputs, output folders.

Every ``phjax`` verb follows the same conventions (README "CLI conventions"):

- a user error is one line on stderr, ``phjax VERB: error: FILE: FIELD: PROBLEM``,
  and exit status 2, with no traceback (``phjax --debug VERB ...`` shows it);
- every output file is written atomically: a temporary file in the same folder,
  then :func:`os.replace`, so an interrupted run never leaves a half-written file;
- an output folder that already holds a file the verb would write is refused
  (exit 2) unless ``--force`` is given.

Verbs raise :class:`CLIError` for user errors; ``phjax.cli.main`` turns it (and
any other exception) into the one-line message.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import traceback
from collections.abc import Iterable, Iterator

__all__ = [
    "CLIError",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "capped_legend",
    "one_line",
    "prepare_out_dir",
    "print_error",
    "run_verb",
    "save_blitted_gif",
    "save_figure",
]

EXIT_OK, EXIT_INFEASIBLE, EXIT_BAD_INPUT = 0, 1, 2


class CLIError(ValueError):
    """A user error (bad input file, field or output folder); one-line message.

    Build it from the parts so every message names what went wrong where:
    ``CLIError("run/result.json", "vehicles[1].segments", "must be a non-empty
    list")`` reads ``run/result.json: vehicles[1].segments: must be a non-empty
    list``.
    """

    def __init__(self, source: str, field: str = "", problem: str = ""):
        parts = [p for p in (source, field, problem) if p]
        super().__init__(one_line(": ".join(parts)))


def one_line(msg) -> str:
    """``msg`` as a single line (newlines and runs of blanks collapsed)."""
    return " ".join(str(msg).split())


def print_error(verb: str, msg, *, kind: str = "error") -> None:
    """Print ``phjax VERB: KIND: MSG`` as one line on stderr."""
    print(f"phjax {verb}: {kind}: {one_line(msg)}", file=sys.stderr)


@contextlib.contextmanager
def atomic_path(path) -> Iterator[str]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    The temporary name keeps the suffix (``.x-abc123.png``), so writers that infer
    the format from the name (``Figure.savefig``) work. On an exception the
    temporary file is removed and ``path`` is left untouched.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    stem, suffix = os.path.splitext(base)
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}-", suffix=suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file 0600: give it the mode a plain open() would
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically; returns the path as a string."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return os.fspath(path)


def atomic_write_text(path, text: str) -> str:
    """Write UTF-8 ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


# A figure's legend lists at most this many entries, so that a crowd's legend
# cannot grow taller than its axes (constrained layout would collapse them).
MAX_LEGEND_ENTRIES = 10


def capped_legend(ax, limit: int = MAX_LEGEND_ENTRIES, *, on=None, **kwargs):
    """``ax.legend(**kwargs)`` (``on.legend``: a figure's, say) over at most
    ``limit`` entries of ``ax``: beyond that, the first ``limit - 1`` and one
    entry counting the rest; returns the legend."""
    handles, labels = ax.get_legend_handles_labels()
    if len(labels) > limit:
        from matplotlib.lines import Line2D

        rest = len(labels) - limit + 1
        handles = handles[: limit - 1] + [Line2D([], [], color="none")]
        labels = labels[: limit - 1] + [f"+ {rest} more"]
    return (ax if on is None else on).legend(handles, labels, **kwargs)


def save_blitted_gif(fig, moving, update, frames, path, *, fps: int = 12) -> str:
    """Write an animated GIF of ``fig`` to ``path`` atomically; returns the path.

    The figure without the ``moving`` artists (the map, axes, ticks) is rendered
    once; for each item of ``frames``, ``update(item)`` moves the artists, and
    only the visible ones are drawn over that background (blitting); Pillow, a
    matplotlib dependency, writes the frames."""
    import numpy as np
    from PIL import Image

    for artist in moving:
        artist.set_animated(True)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for item in frames:
        update(item)
        fig.canvas.restore_region(background)
        for artist in moving:
            if artist.get_visible():
                artist.axes.draw_artist(artist)
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        images.append(Image.fromarray(np.ascontiguousarray(rgb)))
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(1000 / fps), loop=0)
    return os.fspath(path)


def save_figure(fig, path, **kwargs) -> str:
    """``fig.savefig(path, **kwargs)`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return os.fspath(path)


def check_seed(seed: int) -> int:
    """``--seed`` of every verb: an int32 seed, ``[0, 2**31)``.

    Raises:
        CLIError: outside that range.
    """
    if not 0 <= seed < 2**31:
        raise CLIError(f"--seed must lie in [0, 2**31), got {seed}")
    return seed


def prepare_out_dir(out, names: Iterable[str] = (), *, force: bool = False) -> str:
    """Create the output folder and refuse to overwrite unless ``force``.

    Args:
        out: the folder (created with its parents).
        names: file names (relative to ``out``) the verb will write.
        force: allow overwriting those files.

    Returns:
        ``out`` as a string.

    Raises:
        CLIError: the folder cannot be created or written, or it already holds
            one of ``names`` and ``force`` is false.
    """
    out = os.fspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise CLIError(out, "", "the output path exists and is not a folder")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise CLIError(
            out, "", f"cannot create the output folder: {e.strerror or e}"
        ) from None
    if not os.access(out, os.W_OK):
        raise CLIError(out, "", "the output folder is not writable")
    clash = sorted(n for n in set(names) if os.path.exists(os.path.join(out, n)))
    if clash and not force:
        shown = ", ".join(clash[:4]) + (
            f" and {len(clash) - 4} more" if len(clash) > 4 else ""
        )
        raise CLIError(out, "", f"already holds {shown}; use --force to overwrite")
    return out


def run_verb(verb: str, func, args, *, debug: bool = False) -> int:
    """Call ``func(args)``; turn every exception into one line and exit 2.

    User errors (:class:`CLIError`, any ``ValueError``/``TypeError`` from input
    validation, ``OSError``) print their message; anything else prints
    ``internal error: Type: message`` with a hint to rerun with ``--debug``.
    With ``debug`` the traceback is printed instead (still exit 2).
    ``KeyboardInterrupt`` exits 130.
    """
    try:
        return int(func(args))
    except KeyboardInterrupt:
        print_error(verb, "interrupted", kind="error")
        return 130
    except Exception as e:
        if debug:
            traceback.print_exc()
        elif isinstance(e, (ValueError, TypeError)):
            print_error(verb, e)
        elif isinstance(e, OSError):
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            print_error(verb, f"{where}{e.strerror or e}")
        else:
            print_error(
                verb,
                f"internal error: {type(e).__name__}: {e} (rerun as 'phjax --debug "
                f"{verb} ...' for the traceback)",
            )
        return EXIT_BAD_INPUT
