"""Matching joints of two skeletons by name, across the conventions of real files:
prefixes (``mixamorig:``, ``Armature|``, ``Bip01 ``, a prefix every name shares), sides
(``Left``/``L_``/``.L``/``_l``/``lShldr``), synonyms (UpperArm = Arm, ForeArm = Elbow,
UpLeg = Thigh = a sided Hip, Leg = Shin = Knee; "Shoulder" the collar beside an Arm, else
the upper arm) and spine / neck chains matched by order along the body.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np

SIDES = ("left", "right")
#: Joint names a side's limb roles go by (after prefixes, the side and separators are stripped).
LIMB_SYNONYMS = {
    "upperarm": ("upperarm", "arm", "shldr", "uparm"),
    "forearm": ("forearm", "lowerarm", "elbow", "lowarm", "forearmroll"),
    "hand": ("hand", "wrist"),
    "collar": ("collar", "clavicle"),
    "thigh": ("upleg", "upperleg", "thigh", "hip"),
    "shin": ("leg", "lowerleg", "shin", "knee", "calf", "lowleg"),
    "foot": ("foot", "ankle"),
    "toe": ("toebase", "toe", "toes"),
}
CENTRE_SYNONYMS = {"hips": ("hips", "hip", "pelvis"), "head": ("head",)}
#: Chains matched by order along the body, from the hips up.
CHAIN_SYNONYMS = {"spine": ("spine", "chest", "abdomen", "abdomen2", "torso", "upperchest", "back"), "neck": ("neck",)}
PREFIX = re.compile(r"^(?:.*[:|])?(?:bip0*1[ _]?)?", re.IGNORECASE)


def split_name(name: str):
    """(side or None, base) of a joint name: prefixes (``mixamorig:``, ``Armature|``,
    ``Bip01 ``) and separators dropped, lowercase; the side from ``Left``/``Right``,
    ``L``/``R`` prefixes (``L_Arm``, ``lShldr``, ``L UpperArm``) or suffixes (``.L``,
    ``_l``)."""
    bare = PREFIX.sub("", name.strip())
    side = None
    for word, s in (("left", "left"), ("right", "right")):
        if bare.lower().startswith(word):
            side, bare = s, bare[len(word) :]
            break
        if bare.lower().endswith(word):
            side, bare = s, bare[: -len(word)]
            break
    if side is None:
        m = re.match(r"^([LRlr])(?:[ ._-]+|(?=[A-Z]))(.+)$", bare) or re.match(r"^(.+?)[ ._-]+([LRlr])$", bare)
        if m:
            letter, rest = (m.group(1), m.group(2)) if len(m.group(1)) == 1 else (m.group(2), m.group(1))
            side, bare = ("left" if letter.lower() == "l" else "right"), rest
    return side, re.sub(r"[^a-z0-9]", "", bare.lower())


def _without_common_prefix(names: list) -> list:
    """Names less a prefix they all share up to a separator (Fox's ``b_``, ``DEF-``)."""
    if len(names) < 2:
        return list(names)
    common = names[0]
    for n in names[1:]:
        while not n.startswith(common):
            common = common[:-1]
    cut = max(common.rfind(c) for c in "_:|-. ") + 1
    return [n[cut:] for n in names] if cut > 0 else list(names)


@dataclass(frozen=True)
class Skeleton3:
    """What matching and alignment need of a skeleton: names, parents, rest world positions (J, 3)."""

    names: list
    parents: np.ndarray
    positions: np.ndarray


def roles(skeleton: Skeleton3) -> dict:
    """role -> joint: "hips", "head", (side, limb role), ("spine", i) / ("neck", i) up the
    body, and (side, base name) for every other joint."""
    return dict(_roles(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents)))


@functools.lru_cache(maxsize=64)
def _roles(names: tuple, parents: tuple) -> tuple:
    """roles() of a skeleton by its names and parents, once per skeleton (as (key, joint) pairs)."""
    skeleton = Skeleton3(list(names), np.asarray(parents, dtype=np.int64), np.zeros((len(names), 3)))
    J = len(skeleton.names)
    names = _without_common_prefix(skeleton.names)
    depth = np.zeros(J, dtype=np.int64)
    for j in range(J):
        p = skeleton.parents[j]
        depth[j] = depth[p] + 1 if p >= 0 else 0
    parsed = [split_name(n) for n in names]
    found, chains = {}, {"spine": [], "neck": []}

    def claim(key, j):
        """The shallowest joint takes a role; another one keeps its own name as its key."""
        if key in found and depth[found[key]] <= depth[j]:
            j, key = j, (parsed[j][0], parsed[j][1])
        elif key in found:
            loser = found[key]
            found[key] = j
            j, key = loser, (parsed[loser][0], parsed[loser][1])
        if key not in found:
            found[key] = j

    for j, (side, base) in enumerate(parsed):
        stem = re.sub(r"\d+$", "", base)
        if side is None:
            role = next((r for r, names in CENTRE_SYNONYMS.items() if base in names), None)
            chain = next((c for c, names in CHAIN_SYNONYMS.items() if stem in names or base in names), None)
            if role:
                claim(role, j)
            elif chain:
                chains[chain].append(j)
            else:
                claim((None, base), j)
            continue
        limb = next((r for r, names in LIMB_SYNONYMS.items() if base in names or stem in names), None)
        if base == "shoulder" or stem == "shoulder":
            limb = "shoulder"  # the collar, or the upper arm where the side has no other (resolved below)
        claim((side, limb or base), j)
    for side in SIDES:  # "Shoulder": the collar beside an Arm/UpperArm, else the upper arm itself
        if (side, "shoulder") in found:
            j = found.pop((side, "shoulder"))
            claim((side, "collar") if (side, "upperarm") in found else (side, "upperarm"), j)
    for chain, joints in chains.items():
        for i, j in enumerate(sorted(joints, key=lambda j: (depth[j], j))):
            found[(chain, i)] = j
    return tuple(found.items())


def match_joints(source: Skeleton3, target: Skeleton3, mapping=None) -> dict:
    """target joint -> source joint. ``mapping`` (target name or joint index -> source
    name) wins; then roles (:func:`roles`), chains matched by order along the body
    (ends to ends, the rest spread evenly; target joints between matched ones are left
    to share the chain's rotation)."""
    matched = {}
    if mapping:
        for key, value in mapping.items():
            t = _joint_index(target, key, "mapping key (a target joint)")
            matched[t] = _joint_index(source, value, "mapping value (a source joint)")
    src, tgt = roles(source), roles(target)
    for key, t in tgt.items():
        if t in matched or isinstance(key, tuple) and key[0] in CHAIN_SYNONYMS:
            continue
        if key in src:
            matched[t] = src[key]
    for chain in CHAIN_SYNONYMS:
        s_chain = [src[(chain, i)] for i in range(len(src)) if (chain, i) in src]
        t_chain = [tgt[(chain, i)] for i in range(len(tgt)) if (chain, i) in tgt]
        if not s_chain or not t_chain:
            continue
        if len(t_chain) <= len(s_chain):  # every target joint takes the source joint at its place along the chain
            picks = np.round(np.linspace(0, len(s_chain) - 1, len(t_chain))).astype(int) if len(t_chain) > 1 else [0]
            pairs = zip(t_chain, (s_chain[i] for i in picks))
        else:  # every source joint lands on one target joint; the others share the rotation between them
            picks = np.round(np.linspace(0, len(t_chain) - 1, len(s_chain))).astype(int) if len(s_chain) > 1 else [0]
            pairs = zip((t_chain[i] for i in picks), s_chain)
        for t, s in pairs:
            matched.setdefault(t, s)
    used = {}
    for t, s in sorted(matched.items(), key=lambda ts: ts[0]):
        if s in used and mapping is None:
            continue  # one source joint drives one target joint, unless the user said otherwise
        used[s] = t
    return {t: s for s, t in used.items()} if mapping is None else matched


def _joint_index(skeleton: Skeleton3, key, what: str) -> int:
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if not 0 <= key < len(skeleton.names):
            raise ValueError(f"{what} {key} is out of range 0..{len(skeleton.names) - 1}")
        return int(key)
    if key in skeleton.names:
        return skeleton.names.index(key)
    if isinstance(key, str) and re.fullmatch(r"(?:bone )?\d+", key):
        return _joint_index(skeleton, int(key.split()[-1]), what)
    raise ValueError(f"{what} {key!r} is not a joint name; the joints are {skeleton.names}")


# ---------------------------------------------------------------- alignment
