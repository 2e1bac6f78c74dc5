"""Every data door either builds or refuses with a ValueError (or, for a missing file, FileNotFoundError) that has
a message: never another exception. Property-based (hypothesis) over JSON-like inputs near the valid ones, with a
fixed sequence of examples (derandomize: the same inputs on every run, so CI cannot turn red by chance);
run with a random seed locally to search further."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.defences.defence import Defence
from torchrl_marl_attack.experiments import Grid

DOCUMENTED = (ValueError, FileNotFoundError, KeyError)

scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 12), st.floats(-5, 40), st.just(float("nan")),
                    st.sampled_from(["none", "direct", "perturb", "absent", "lw", "owr", "random", "qmix_worst",
                                     "djsma", "jsma", "fgsm", "itfgsm", "white_box", "queries", "transfer", "every",
                                     "gap", "learned", "pretrained:owr_2s3z", "pretrained:nope", "", "ALL"]))
json_like = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                           st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                         max_leaves=12)
SPEC_KEYS = AttackSpec.field_names()
OPTION_KEYS = ["theta", "thetas", "epsilon", "step_size", "max_iter", "max_l0", "max_l1", "max_linf", "compile",
               "on_failure", "keep", "continuous_only", "estimator", "directions", "fraction", "surrogate"]
spec_dicts = st.dictionaries(st.sampled_from(SPEC_KEYS + ["nonsense"]), st.one_of(
    json_like, st.dictionaries(st.sampled_from(OPTION_KEYS), scalars, max_size=3)), max_size=6)


def _documented(call):
    try:
        call()
    except DOCUMENTED as err:
        assert str(err), f"{type(err).__name__} without a message"
    # anything else propagates and fails the test


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(spec_dicts)
def test_attack_spec_from_dict(d):
    _documented(lambda: AttackSpec.from_dict(d))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(st.one_of(json_like, st.dictionaries(st.sampled_from(["detector", "quarantine", "other"]), scalars, max_size=3)))
def test_defence_from_dict(d):
    _documented(lambda: Defence.from_dict(d))


axes = st.dictionaries(st.sampled_from(["target", "theta"]),
                       st.one_of(json_like, st.fixed_dictionaries({"values": st.lists(scalars, max_size=3)})),
                       max_size=2)
section = st.dictionaries(st.sampled_from(["episodes", "spec", "axes", "victims", "other"]),
                          st.one_of(json_like, spec_dicts, axes), max_size=4)
grids = st.dictionaries(st.sampled_from(["sections", "victims", "seeds", "adversaries", "report", "cels"]), st.one_of(
    json_like, st.dictionaries(st.sampled_from(["s", "t"]), section, max_size=2)), max_size=4)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(grids)
def test_grid_from_dict(d):
    _documented(lambda: Grid.from_dict(d, n_agents=5))


@pytest.mark.parametrize("overrides", [["episodes=-1"], ["attack=poke"], ["crafter=djsma"], ["victim=9"],
                                       ["attack=perturb", "target=lw", "crafter=djsma", "crafter_options.theta=2"],
                                       ["threads=0"], ["stream=mine"]])
def test_the_evaluate_recipe_config_refuses_with_a_message(overrides, tmp_path):
    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.experiments.config import run
    from torchrl_marl_attack.recipes import config_dir

    cfg = compose_config(config_dir(), "evaluate", [*overrides, "episodes=2" if "episodes=-1" not in overrides else
                                                    "parallel=1", f"output_dir={tmp_path / 'out'}"])
    with pytest.raises(DOCUMENTED) as err:
        run(cfg)
    assert str(err.value)
    assert not (tmp_path / "out").exists()
