"""Two policies on the same episodes: did one really solve more of them?

Every model of a table plays the same episodes (the seeds belong to the level and skill, not to the model), so two
models can be compared episode by episode. Episodes both solved or both failed say nothing about which is better;
only the discordant ones do: solved by A alone, or by B alone. If the two were equally good, each discordant
episode would fall to either side with probability 1/2, so the exact McNemar test is a two-sided binomial test on
that split. It is sharper than comparing two means with their unpaired standard errors, because the scene's own
difficulty, shared by both models, cancels.

What it does not measure is how far another training run would move either model (README, the repeats): a
p-value here says whether this checkpoint beats that one on these scenes, not whether the method does.
"""
from __future__ import annotations

from math import comb
from typing import Mapping


def mcnemar_p(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value of a_only against b_only discordant episodes (1.0 when there are none)."""
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def _successes(summary: Mapping) -> dict[str, bool]:
    outcomes = summary.get("outcomes")
    if not outcomes:
        raise ValueError(f"{summary.get('command') or 'a run'}: its results.json keeps no episode outcomes "
                         "(rerun its evaluation command: a finished log adds them without playing again)")
    return dict(zip(outcomes["key"], outcomes["success"]))


def paired(a: Mapping, b: Mapping, a_name: str = "a", b_name: str = "b") -> dict:
    """A's and B's summaries (results.json) compared episode by episode: how many only A solved
    (`<a_name>_only`), only B, and the exact McNemar p-value of that split. Runs of other scenes (variation or
    evaluation seed) are refused, and so are runs with episodes the other lacks: a paired test pairs every one."""
    for field in ("variation", "seed"):
        if a.get(field) != b.get(field):
            raise ValueError(f"a paired comparison needs the same episodes: {field} {a.get(field)!r} against "
                             f"{b.get(field)!r}")
    sa, sb = _successes(a), _successes(b)
    if sa.keys() != sb.keys():
        odd = sorted(sa.keys() ^ sb.keys())
        raise ValueError(f"a paired comparison needs the same episodes; {len(odd)} are in one run only, "
                         f"e.g. {odd[0]}")
    a_only = sum(sa[k] and not sb[k] for k in sa)
    b_only = sum(sb[k] and not sa[k] for k in sa)
    return {"episodes": len(sa), f"{a_name}_only": a_only, f"{b_name}_only": b_only,
            "p_value": float(f"{mcnemar_p(a_only, b_only):.3g}")}  # 3 significant digits: tiny ones stay > 0


def has_outcomes(*summaries: Mapping) -> bool:
    """Whether every summary keeps its episodes' outcomes (results.json files written before they did do not)."""
    return all(s.get("outcomes") for s in summaries)
