"""Where and how big: the spatial and size relations that pick one object out of the candidates.

Selectors ("the leftmost", "the tallest", "the second from the right", "the middle one") rank the candidates
on a side of the policy camera's view or on a size. Relations ("behind the mug", "between the can and the
block", "closest to you") compare each candidate with anchor objects, already resolved by `grounding.py`.
A lead smaller than a tie margin is no lead: two objects equally far left raise `NoMatchingObject` rather than
a guess, because a wrong target is worse than none.

Views are (up, left) in the policy image (`Thing.view`): up is away from the robot, left is the robot's left.
"""
from __future__ import annotations

import numpy as np

from pivot_r.vlm.base import NoMatchingObject
from pivot_r.vlm.expressions import Description, Relation, Selector
from pivot_r.vlm.things import Thing, names_of

# Two objects whose lead on a side or size differs by less than this are a tie: "the leftmost" of two objects
# side by side within a centimetre is not clear to anyone.
TIE_M = 0.01
TIE_SIZE = 0.08      # ... and relative sizes within 8 % are a tie


def _side_value(t: Thing, side: str) -> float:
    up, left = t.view
    return {"left": left, "right": -left, "back": up, "front": -up}[side]


def _size_value(t: Thing, attr: str) -> float:
    return {"tall": t.height, "short": -t.height, "big": t.volume, "small": -t.volume, "thin": -t.width,
            "wide": t.width, "flat": -t.thickness}[attr]


def _value(t: Thing, key: str) -> float:
    return _side_value(t, key) if key in ("left", "right", "back", "front") else _size_value(t, key)


def _tie(a: float, b: float, key: str) -> bool:
    if key in ("left", "right", "back", "front"):
        return abs(a - b) < TIE_M
    return abs(a - b) <= TIE_SIZE * max(abs(a), abs(b))


def _leader(cands: list[Thing], sel: Selector, why: str) -> Thing:
    ranked = sorted(cands, key=lambda t: -_value(t, sel.key))
    k = sel.ordinal or 1
    idx = k - 1 if k > 0 else len(ranked) + k
    if not 0 <= idx < len(ranked):
        raise NoMatchingObject(f"{why}: there are only {len(ranked)} candidates ({names_of(ranked)})")
    pick = ranked[idx]
    vals = [_value(t, sel.key) for t in ranked]
    for j in (idx - 1, idx + 1):
        if 0 <= j < len(ranked) and _tie(vals[idx], vals[j], sel.key):
            raise NoMatchingObject(f"{why}: {pick.name} and {ranked[j].name} are tied on {sel.key!r}")
    return pick


def related(rel: Relation, anchors: list[Thing], cands: list[Thing], why: str) -> list[Thing]:
    """The candidates that stand in `rel` to its resolved `anchors` (or to the robot / the back of the table),
    best first (several only when they tie)."""
    if rel.anchors and rel.anchors[0] == "robot":
        side = {"near": "front", "front": "front", "far": "back", "behind": "back"}.get(rel.kind)
        if side is None:
            raise NoMatchingObject(f"{why}: cannot tell what is {rel.kind} of the robot")
        return [_leader(cands, Selector(side), why)]
    if rel.anchors and rel.anchors[0] == "back":
        side = {"near": "back", "front": "front", "far": "front"}.get(rel.kind, "back")
        return [_leader(cands, Selector(side), why)]
    others = [t for t in cands if all(t.name != a.name for a in anchors)]
    if not others:
        raise NoMatchingObject(f"{why}: nothing else is there besides {names_of(anchors)}")
    if rel.kind == "between":
        a, b = anchors[0].view, anchors[1].view
        ab = b - a
        span = float(np.linalg.norm(ab)) or 1e-6
        scored = []
        for t in others:
            s = float((t.view - a) @ ab) / span ** 2          # where along A -> B it stands (0..1 inside)
            from_a = t.view - a
            off = abs(float(ab[0] * from_a[1] - ab[1] * from_a[0])) / span   # how far off the line
            if 0.0 < s < 1.0 and off < 0.6 * span:
                scored.append((off + abs(s - 0.5) * span * 0.5, t))
        if not scored:
            raise NoMatchingObject(f"{why}: nothing stands between {anchors[0].name} and {anchors[1].name}")
        scored.sort(key=lambda x: x[0])
        return [scored[0][1]]
    anchor = anchors[0]
    d = {t.name: t.view - anchor.view for t in others}
    dist = {n: float(np.linalg.norm(v)) for n, v in d.items()}
    if rel.kind in ("near", "far"):
        ranked = sorted(others, key=lambda t: dist[t.name] * (1 if rel.kind == "near" else -1))
        if len(ranked) > 1 and abs(dist[ranked[0].name] - dist[ranked[1].name]) < TIE_M:
            raise NoMatchingObject(f"{why}: {ranked[0].name} and {ranked[1].name} are equally {rel.kind} to "
                                   f"{anchor.name}")
        return [ranked[0]]
    u = {"left": np.array([0.0, 1.0]), "right": np.array([0.0, -1.0]), "front": np.array([-1.0, 0.0]),
         "behind": np.array([1.0, 0.0])}[rel.kind]
    scored = []
    for t in others:
        along = float(d[t.name] @ u)
        across = abs(float(d[t.name][0] * u[1] - d[t.name][1] * u[0]))
        if along > 0.01 and across <= 1.5 * along:          # within ~56 degrees of straight that way
            # prefer the object most squarely that way, then the nearer one
            scored.append((across / along + dist[t.name] / 0.15, t))
    if not scored:
        raise NoMatchingObject(f"{why}: nothing is {rel.kind} {anchor.name}")
    scored.sort(key=lambda x: x[0])
    return [s[1] for s in scored]


def select(d: Description, cands: list[Thing], why: str) -> list[Thing]:
    """Apply the middle / ordinal / side / size words. The outermost prenominal superlative picks ("the
    *leftmost* tall cup", "the *tallest* one on the right"); the others narrow the field first."""
    if len(cands) <= 1 and not d.selectors:
        return cands
    sels = list(d.selectors)
    pre = [s for s in sels if s.before_head]
    post = [s for s in sels if not s.before_head]
    if pre:
        picker, filters = pre[0], pre[1:] + post
    elif len(post) == 1:
        picker, filters = post[0], []
    elif post:
        picker, filters = None, post   # "the one at the back on the left": a corner
    else:
        picker, filters = None, []
    if picker is None and len(filters) > 1:
        keys = [f.key for f in filters]
        combined = lambda t: sum(_value(t, k) for k in keys)  # noqa: E731
        ranked = sorted(cands, key=lambda t: -combined(t))
        if len(ranked) > 1 and abs(combined(ranked[0]) - combined(ranked[1])) < TIE_M:
            raise NoMatchingObject(f"{why}: {ranked[0].name} and {ranked[1].name} fit it equally")
        return ranked[:1]
    for f in filters:
        if len(cands) <= 1:
            break
        vals = [_value(t, f.key) for t in cands]
        mid = (max(vals) + min(vals)) / 2
        cands = [t for t, v in zip(cands, vals) if v >= mid]
    if d.middle:
        return [_middle(cands, why)] if len(cands) > 1 else cands
    if picker is not None:
        if len(cands) == 1 and picker.ordinal in (None, 1, -1):
            return cands
        return [_leader(cands, picker, why)]
    return cands


def _middle(cands: list[Thing], why: str) -> Thing:
    """The middle one of a row: along the direction the objects spread most (usually left to right)."""
    if len(cands) % 2 == 0:
        raise NoMatchingObject(f"{why}: {len(cands)} objects ({names_of(cands)}) have no single middle one")
    views = np.stack([t.view for t in cands])
    axis = int(np.argmax(views.max(0) - views.min(0)))
    order = np.argsort(views[:, axis])
    mid = order[len(cands) // 2]
    gaps = np.abs(views[order, axis] - views[mid, axis])
    if np.sort(gaps)[1] < TIE_M:
        raise NoMatchingObject(f"{why}: no single object stands in the middle")
    return cands[int(mid)]
