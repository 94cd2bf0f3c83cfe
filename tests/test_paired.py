"""The paired comparison of two runs on the same episodes (exact McNemar)."""
import pytest

from pivot_r.core.paired import has_outcomes, mcnemar_p, paired


def run(successes, variation="seen", seed=10_000):
    keys = [f"1/pick/{i}" for i in range(len(successes))]
    return {"variation": variation, "seed": seed, "outcomes": {"key": keys, "success": list(successes)}}


def test_the_p_value_is_the_two_sided_binomial_tail_of_the_discordant_split():
    assert mcnemar_p(0, 0) == 1.0 and mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(5, 0) == mcnemar_p(0, 5) == pytest.approx(2 / 32)      # 2 * 0.5 ** 5
    assert mcnemar_p(8, 2) == pytest.approx(2 * (1 + 10 + 45) / 1024)        # P(X <= 2), X ~ Bin(10, 1/2)
    assert mcnemar_p(25, 28) > 0.5 and mcnemar_p(79, 11) < 1e-10


def test_only_the_discordant_episodes_count():
    a = run([True, True, False, False, True, False])
    b = run([True, False, True, False, False, False])
    assert paired(a, b, "pivot_r", "gr1") == {"episodes": 6, "pivot_r_only": 2, "gr1_only": 1,
                                              "p_value": float(f"{mcnemar_p(2, 1):.3g}")}
    assert paired(a, a)["p_value"] == 1.0  # a run against itself: nothing discordant


def test_runs_of_other_episodes_are_refused():
    a = run([True, False])
    with pytest.raises(ValueError, match="variation"):
        paired(a, run([True, False], variation="unseen_table"))
    with pytest.raises(ValueError, match="seed"):
        paired(a, run([True, False], seed=1))
    with pytest.raises(ValueError, match="1 are in one run only"):
        paired(a, run([True, False, True]))
    older = {k: v for k, v in a.items() if k != "outcomes"}
    assert not has_outcomes(a, older) and has_outcomes(a, a)
    with pytest.raises(ValueError, match="no episode outcomes"):
        paired(a, older)
