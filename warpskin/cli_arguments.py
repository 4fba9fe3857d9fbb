"""The ``warpskin`` command's arguments: their types and checks (each bad value is one
:class:`CommandError` line naming the option and what it expected), and the weights and
motion files they name, read for a character."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

import numpy as np

#: The files this run's options name as outputs, removed when the run fails or is interrupted.
NAMED_OUTPUTS: list[Path] = []


class CommandError(ValueError):
    pass


def parse_size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 16 or h < 16:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (at least 16x16), found {text!r}") from None


def check_output(path, suffixes) -> Path:
    """The output path, checked before any work: a known extension, an existing and
    writable folder (CommandError naming the final path otherwise)."""
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise CommandError(
            f"{out}: the output must end in {' or '.join(suffixes)}, found {out.suffix or 'no extension'!r}"
        )
    folder = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise CommandError(f"{out}: is a folder; name the file to write")
    NAMED_OUTPUTS.append(out)
    if not folder.is_dir():
        raise CommandError(f"{out}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise CommandError(f"{out}: the folder {folder} is not writable")
    return out


def finite_number(text: str, fits, expected: str) -> float:
    """An option's number: finite and ``fits(value)``, else argparse's one-line error."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and fits(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, found {text!r}")
    return value


def positive_fps(text: str) -> float:
    return finite_number(text, lambda v: v > 0, "a positive number of frames per second")


def positive_number(text: str) -> float:
    return finite_number(text, lambda v: v > 0, "a positive number")


def duration_seconds(text: str) -> float:
    return finite_number(text, lambda v: v >= 0, "a duration in seconds, 0 or more")


def one_line_warnings():
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warpskin: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def weights_for(character, weights_file=None, *, progress=True):
    """(n, K) weights: a file's, automatic ones (``weights_file="auto"``), the glTF
    file's own, or harmonic weights from the handles."""
    from .playback import default_weights
    from .progress import bar
    from .weights import load_weights

    if weights_file == "auto":
        from .automatic_weights import auto_weights

        solving = bar(
            character.skeleton.num_bones,
            f"automatic weights, {character.mesh.num_vertices} vertices",
            unit="bone",
            enabled=progress,
        )
        try:
            return auto_weights(character.mesh, character.skeleton, progress=solving.update)
        finally:
            solving.close()
    if weights_file:
        return load_weights(
            weights_file, num_vertices=character.mesh.num_vertices, num_bones=character.skeleton.num_bones
        )
    if character.weights is not None:
        return character.weights
    solving = bar(
        character.skeleton.num_bones,
        f"harmonic weights, {character.mesh.num_vertices} vertices",
        unit="bone",
        enabled=progress,
    )
    try:
        return default_weights(character, progress=solving.update)
    finally:
        solving.close()


def motion_clip(character, motion_path, map_path=None, animation=None):
    """A character's clip from a motion file (retargeted), and the motion."""
    import json

    from .motion import load_motion
    from .retargeting import retarget

    mapping = None
    if map_path:
        try:
            mapping = json.loads(Path(map_path).read_text())
        except (OSError, ValueError) as err:
            raise CommandError(
                f"{map_path}: cannot read the joint map ({err}); it is a JSON object of target joint -> source joint"
            )
        if not isinstance(mapping, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()
        ):
            raise CommandError(
                f"{map_path}: the joint map must be a JSON object of target joint name -> source joint name"
            )
    motion = load_motion(motion_path, animation=animation)
    return retarget(motion, character, mapping=mapping), motion
