"""The policies and their action tokenizer: shapes, losses, prompts, presets, bins (no dataset needed).

Training on real MiniWave data is in test_train.py; here every model runs on random tokens of the right
shapes, which is enough to check what flows where.
"""
from __future__ import annotations

import io

import pytest
import torch

from pivot_r.models import MODELS, PIVOTR, make_model
from pivot_r.models.config import PRESETS, ModelConfig, get_preset
from pivot_r.models.tokenizer import ActionTokenizer

TOKEN_DIM, TEXT_DIM, B = 24, 20, 5
SMALL = PRESETS["smoke"].override(d_model=32, heads=2, dropout=0.0)


def make_batch(cfg: ModelConfig, seed: int = 0, L: int = 22) -> dict:
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(B, L, dtype=torch.bool)
    mask[:, 10:16] = False   # a short primitive (positions 0..9) ...
    mask[0, 19:] = False     # ... and one shorter instruction
    return {"obs_tokens": torch.randn(B, cfg.history, 49, TOKEN_DIM, generator=g),
            "state": torch.randn(B, cfg.history, 7, generator=g),
            "text_tokens": torch.randn(B, L, TEXT_DIM, generator=g), "text_mask": mask,
            "waypoint_tokens": torch.randn(B, 49, TOKEN_DIM, generator=g),
            "action": torch.rand(B, 7, generator=g) * 2 - 1}


# --------------------------------------------------------------------------------------- tokenizer
@pytest.mark.parametrize("kind", ["uniform", "quantile"])
def test_tokenizer_round_trip_within_a_bin(kind):
    g = torch.Generator().manual_seed(1)
    train = torch.cat([torch.rand(4000, 7, generator=g) ** 3 * 2 - 1,          # skewed towards -1
                       torch.zeros(2000, 7), torch.ones(2000, 7), -torch.ones(2000, 7)])  # exact values repeat
    tok = ActionTokenizer(256, kind).fit(train)
    a = torch.rand(1000, 7, generator=g) * 2 - 1
    bins = tok.encode(a)
    assert bins.dtype == torch.int64 and bins.shape == a.shape
    assert int(bins.min()) >= 0 and int(bins.max()) < 256
    back = tok.decode(bins)
    lo = torch.gather(tok.edges, 1, bins.T).T
    hi = torch.gather(tok.edges, 1, bins.T + 1).T
    assert torch.all(back >= lo - 1e-6) and torch.all(back <= hi + 1e-6), "a decoded value left its bin"
    assert torch.all((a >= lo - 1e-6) & (a <= hi + 1e-6))
    # values that fill most of their bin decode exactly (no drift from a bin midpoint)
    exact = torch.tensor([[-1.0] * 7, [0.0] * 7, [1.0] * 7])
    assert torch.allclose(tok.decode(tok.encode(exact)), exact, atol=1e-6)
    # out-of-range actions are clamped, never an index error
    assert torch.equal(tok.encode(torch.full((1, 7), 3.0)), tok.encode(torch.ones(1, 7)))


def test_uniform_bins_have_equal_width_and_quantile_bins_equal_mass():
    g = torch.Generator().manual_seed(2)
    data = torch.randn(20000, 7, generator=g).mul(0.3).clamp(-1, 1)
    uni = ActionTokenizer(256, "uniform")
    widths = uni.edges[:, 1:] - uni.edges[:, :-1]
    assert torch.allclose(widths, torch.full_like(widths, 2 / 256))
    # unfitted uniform bins decode to midpoints: error at most half a bin
    a = torch.rand(500, 7, generator=g) * 2 - 1
    assert float((uni.decode(uni.encode(a)) - a).abs().max()) <= 1 / 256 + 1e-6
    q = ActionTokenizer(256, "quantile").fit(data)
    counts = torch.stack([torch.bincount(q.encode(data)[:, d], minlength=256) for d in range(7)])
    assert counts.min() >= 0.5 * 20000 / 256 and counts.max() <= 1.5 * 20000 / 256
    u_counts = torch.bincount(uni.encode(data)[:, 0], minlength=256)
    assert u_counts.max() > 2 * 20000 / 256, "uniform bins of a peaked distribution should be unequal"


def test_tokenizer_refuses_bad_use_and_survives_weights_only_checkpoints():
    with pytest.raises(ValueError, match="unknown bin kind 'log'"):
        ActionTokenizer(256, "log")
    with pytest.raises(RuntimeError, match="fit"):
        ActionTokenizer(256, "quantile").encode(torch.zeros(1, 7))
    with pytest.raises(ValueError, match="7 dimensions"):
        ActionTokenizer().encode(torch.zeros(3, 6))
    with pytest.raises(ValueError, match=r"\[0, 256\)"):
        ActionTokenizer().decode(torch.full((1, 7), 256))
    tok = ActionTokenizer(256, "quantile").fit(torch.rand(300, 7) * 2 - 1)
    buf = io.BytesIO()
    torch.save(tok.state_dict(), buf)
    buf.seek(0)
    back = ActionTokenizer.from_state_dict(torch.load(buf, weights_only=True))
    a = torch.rand(50, 7) * 2 - 1
    assert torch.equal(back.encode(a), tok.encode(a)) and torch.equal(back.decode(tok.encode(a)), tok.decode(tok.encode(a)))
    with pytest.raises(ValueError, match="uniform"):
        ActionTokenizer(256, "uniform").load_state_dict(tok.state_dict())


@pytest.mark.parametrize("kind", ["uniform", "quantile"])
def test_soft_targets_are_distributions_centred_on_the_action_and_as_wide_as_sigma(kind):
    tok = ActionTokenizer(256, kind).fit(torch.rand(5000, 7) * 2 - 1)
    a = torch.tensor([[0.3, -0.5, 0.0, 0.9, -0.9, 0.1, 1.0]])
    for sigma in (0.01, 0.05):
        p = tok.soft_targets(a, sigma)[0]                                    # (7, 256)
        assert p.shape == (7, 256) and torch.allclose(p.sum(-1), torch.ones(7)) and bool((p >= 0).all())
        # the most likely bin is the action's own bin, and the spread is sigma (inside the range)
        assert torch.equal(p.argmax(-1), tok.encode(a)[0])
        centres = 0.5 * (tok.edges[:, 1:] + tok.edges[:, :-1])
        mean = (p * centres).sum(-1)
        sd = ((p * (centres - mean[:, None]) ** 2).sum(-1)).sqrt()
        assert torch.allclose(mean[:6], a[0, :6], atol=0.01)
        assert torch.allclose(sd[:6], torch.full((6,), sigma), rtol=0.25, atol=0.005)
    # a tiny sigma is the one-hot target of the hard loss
    assert torch.equal(tok.soft_targets(a, 1e-5)[0].argmax(-1), tok.encode(a)[0])
    assert float(tok.soft_targets(a, 1e-5)[0].max(-1).values.min()) > 0.99


def test_label_sigma_changes_the_action_loss_and_tiny_sigma_recovers_hard_cross_entropy():
    torch.manual_seed(0)
    hard = make_model("rt1", SMALL, TOKEN_DIM, TEXT_DIM)
    action = make_batch(hard.cfg)["action"]
    # a confident prediction of the right bin: near-zero loss for one-hot targets, not for wide soft ones
    logits = 12.0 * torch.nn.functional.one_hot(hard.tokenizer.encode(action), 256).float()
    tiny = make_model("rt1", SMALL.override(label_sigma=1e-5), TOKEN_DIM, TEXT_DIM)
    wide = make_model("rt1", SMALL.override(label_sigma=0.05), TOKEN_DIM, TEXT_DIM)
    l_hard = hard.action_loss(logits, action)
    assert float(l_hard) < 0.01
    assert torch.allclose(tiny.action_loss(logits, action), l_hard, atol=1e-4)
    assert float(wide.action_loss(logits, action)) > 1.0
    with pytest.raises(ValueError, match="label_sigma"):
        SMALL.override(label_sigma=-0.1)


# ------------------------------------------------------------------------------------------ models
@pytest.mark.parametrize("name", list(MODELS))
def test_every_model_gives_losses_actions_and_gradients(name):
    torch.manual_seed(0)
    model = make_model(name, SMALL, TOKEN_DIM, TEXT_DIM)
    batch = make_batch(model.cfg)
    out = model(batch)
    expected = {"loss", "loss_act"} | ({"loss_scene"} if model.uses_waypoint else set())
    assert set(out) == expected
    assert all(torch.isfinite(v) and v.ndim == 0 for v in out.values())
    # 256 equally likely bins at init: cross-entropy near log(256)
    assert abs(out["loss_act"].item() - torch.log(torch.tensor(256.0)).item()) < 0.5
    if model.uses_waypoint:
        assert torch.isclose(out["loss"], out["loss_act"] + out["loss_scene"])
    out["loss"].backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads), "a parameter got no gradient (DDP would fail on it)"
    logits = model.action_logits(batch)
    assert logits.shape == (B, 7, 256)
    action = model.act({k: v for k, v in batch.items() if k not in ("action", "waypoint_tokens")})
    assert action.shape == (B, 7) and action.dtype == torch.float32
    assert float(action.abs().max()) <= 1.0


def test_scene_module_predicts_a_waypoint_feature_that_training_pulls_to_the_target():
    torch.manual_seed(0)
    model = make_model("pivot_r", SMALL.override(lr=3e-3), TOKEN_DIM, TEXT_DIM)
    batch = make_batch(model.cfg)
    feature = model.predict_waypoint(batch)
    assert feature.shape == (B, 49, TOKEN_DIM)
    # the action module accepts a given F_M' (the asynchronous executor's use) and gives the same as inside
    model.eval()
    assert torch.allclose(model.action_logits(batch, model.predict_waypoint(batch)), model.action_logits(batch), atol=1e-6)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    first = None
    for _ in range(40):
        out = model(batch)
        first = first if first is not None else (out["loss_scene"].item(), out["loss_act"].item())
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    assert out["loss_scene"].item() < 0.7 * first[0] and out["loss_act"].item() < 0.7 * first[1]


def test_primitive_reaches_pivot_r_but_not_the_instruction_only_baselines():
    torch.manual_seed(0)
    for name in MODELS:
        model = make_model(name, SMALL, TOKEN_DIM, TEXT_DIM).eval()
        batch = make_batch(model.cfg)
        other = dict(batch, text_tokens=batch["text_tokens"].clone())
        other["text_tokens"][:, :SMALL.primitive_tokens] += 5.0    # a different primitive text
        changed = not torch.allclose(model.action_logits(batch), model.action_logits(other))
        assert changed == (name == "pivot_r"), name
        assert model.use_primitive == (name == "pivot_r") and model.cfg.use_primitive == model.use_primitive
    forced = make_model("rt1", SMALL.override(use_primitive=True), TOKEN_DIM, TEXT_DIM).eval()
    batch = make_batch(forced.cfg)
    other = dict(batch, text_tokens=batch["text_tokens"].clone())
    other["text_tokens"][:, :SMALL.primitive_tokens] += 5.0
    assert not torch.allclose(forced.action_logits(batch), forced.action_logits(other))
    # padded text tokens are ignored: changing them changes nothing
    pivot = make_model("pivot_r", SMALL, TOKEN_DIM, TEXT_DIM).eval()
    padded = dict(batch, text_tokens=batch["text_tokens"].clone())
    padded["text_tokens"][~batch["text_mask"]] = 100.0
    assert torch.allclose(pivot.action_logits(batch), pivot.action_logits(padded), atol=1e-5)


def test_action_prompt_lets_pivot_r_action_module_read_the_text_beside_a_fixed_waypoint_feature():
    """The paper's action module reads only F_M', the frames and the states: given F_M', the text changes
    nothing. With `action_prompt` it reads P_t too (padding still ignored), and trains."""
    torch.manual_seed(0)
    for flag in (False, True):
        model = make_model("pivot_r", SMALL.override(action_prompt=flag), TOKEN_DIM, TEXT_DIM).eval()
        batch = make_batch(model.cfg)
        feature = model.predict_waypoint(batch)
        other = dict(batch, text_tokens=batch["text_tokens"].clone())
        other["text_tokens"][:, :SMALL.primitive_tokens] += 5.0
        padded = dict(batch, text_tokens=batch["text_tokens"].clone())
        padded["text_tokens"][~batch["text_mask"]] = 100.0
        logits = model.action_logits(batch, feature)
        assert torch.allclose(logits, model.action_logits(other, feature)) == (not flag)
        assert torch.allclose(logits, model.action_logits(padded, feature), atol=1e-5)
    model.train()
    model(batch)["loss"].backward()
    assert model.action_module[0].cross_attention.query.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="action_prompt"):
        SMALL.override(action_prompt=1)


def test_waypoint_position_reads_where_the_gripper_will_be_from_the_predicted_waypoint_and_learns_it():
    """With `waypoint_position`, p' is read from F_M' alone (the frames do not change it), the action module
    sees p' minus the current position, training needs the target and adds L_position, and a few steps on
    one batch fit p' to it."""
    torch.manual_seed(0)
    model = make_model("pivot_r", SMALL.override(waypoint_position=True), TOKEN_DIM, TEXT_DIM)
    batch = make_batch(model.cfg)
    with pytest.raises(ValueError, match="waypoint_position"):
        model(batch)
    batch["waypoint_position"] = torch.tensor([0.5, 0.1, 0.2]) + 0.05 * torch.randn(B, 3)
    model.eval()
    feature = model.predict_waypoint(batch)
    gripper = model.waypoint_gripper(feature)
    assert gripper.shape == (B, 3)
    moved = dict(batch, obs_tokens=batch["obs_tokens"] + 1.0)
    assert torch.equal(model.waypoint_gripper(feature), gripper)
    logits = model.action_logits(moved, feature)
    assert torch.allclose(model.action_logits(moved, feature, gripper=gripper), logits)
    assert not torch.allclose(model.action_logits(moved, feature, gripper=gripper + 0.1), logits)
    model.train()
    out = model(batch)
    assert torch.allclose(out["loss"], out["loss_scene"] + out["loss_act"] + out["loss_position"])
    first = out["loss_position"].item()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(60):
        optimizer.zero_grad()
        model(batch)["loss"].backward()
        optimizer.step()
    assert model(batch)["loss_position"].item() < 0.2 * first
    # the paper's PIVOT-R has no such head and no such loss
    plain = make_model("pivot_r", SMALL, TOKEN_DIM, TEXT_DIM)
    assert "loss_position" not in plain(batch) and not hasattr(plain, "position_head")
    with pytest.raises(ValueError, match="waypoint_position"):
        SMALL.override(waypoint_position="yes")


@pytest.mark.parametrize("name", MODELS)
def test_frame_level_channels_reach_the_state_token_only_when_asked(name):
    """state_frame_channels = n: each frame's last n token channels (frame-level: the same in every token) join
    its state in the state MLP, raw, so they change the state token; without the option they do not."""
    torch.manual_seed(0)
    for n in (0, 4):
        model = make_model(name, SMALL.override(state_frame_channels=n), TOKEN_DIM, TEXT_DIM).eval()
        batch = make_batch(model.cfg)
        other = dict(batch, obs_tokens=batch["obs_tokens"].clone())
        other["obs_tokens"][..., -4:] += 1.0
        assert model.stem.state_mlp[0].in_features == model.cfg.history * (7 + n)
        assert torch.allclose(model.stem.state(batch), model.stem.state(other)) == (n == 0), (name, n)
        assert model.action_logits(batch).shape == (B, 7, model.cfg.bins)
    with pytest.raises(ValueError, match="state_frame_channels"):
        SMALL.override(state_frame_channels=TOKEN_DIM + 1000)


@pytest.mark.parametrize("name", MODELS)
def test_token_channels_from_hides_the_first_channels_from_every_model(name):
    """token_channels_from = k: the models read channels [k:] of each frozen token, for acting and for the scene
    target, so changing channels [:k] changes nothing; predicted frames are as wide as what they read."""
    torch.manual_seed(0)
    model = make_model(name, SMALL.override(token_channels_from=16), TOKEN_DIM, TEXT_DIM).eval()
    batch = make_batch(model.cfg)
    other = {k: v.clone() for k, v in batch.items()}
    other["obs_tokens"][..., :16] += 3.0
    other["waypoint_tokens"][..., :16] -= 3.0
    assert torch.equal(model.action_logits(batch), model.action_logits(other))
    assert torch.equal(model(batch)["loss"], model(other)["loss"])
    other["obs_tokens"][..., 16:] += torch.randn(other["obs_tokens"][..., 16:].shape)  # not a constant: layer norm
    assert not torch.allclose(model.action_logits(batch), model.action_logits(other))
    if name == "pivot_r":
        assert model.predict_waypoint(batch).shape == (B, 49, TOKEN_DIM - 16)
    with pytest.raises(ValueError, match="token_channels_from"):
        SMALL.override(token_channels_from=SMALL.token_dim)


def test_bad_batches_and_names_fail_with_clear_errors():
    model = make_model("pivot_r", SMALL, TOKEN_DIM, TEXT_DIM)
    batch = make_batch(model.cfg)
    with pytest.raises(ValueError, match=r"batch\['obs_tokens'\] has shape"):
        model(dict(batch, obs_tokens=batch["obs_tokens"][:, :2]))
    with pytest.raises(ValueError, match="waypoint_tokens"):
        model({k: v for k, v in batch.items() if k != "waypoint_tokens"})
    with pytest.raises(ValueError, match="unknown model 'rt2'"):
        make_model("rt2", SMALL, TOKEN_DIM, TEXT_DIM)
    with pytest.raises(ValueError, match="unknown preset 'gpu'.*paper, cpu, smoke"):
        get_preset("gpu")
    with pytest.raises(ValueError, match="bin_kind 'log'"):
        ModelConfig(bin_kind="log")
    with pytest.raises(ValueError, match="multiple of heads"):
        ModelConfig(d_model=100, heads=8)
    with pytest.raises(ValueError, match="scene_layers must be a positive integer"):
        ModelConfig(scene_layers=0)


def test_presets_and_the_paper_size():
    assert set(PRESETS) == {"paper", "cpu", "smoke"}
    paper = PRESETS["paper"]
    assert (paper.scene_layers, paper.action_layers, paper.d_model, paper.heads, paper.dropout, paper.lr,
            paper.history, paper.token_dim, paper.bins) == (12, 3, 512, 8, 0.1, 3e-5, 3, 768, 256)
    model = make_model("pivot_r", paper, paper.token_dim, paper.text_dim)
    assert len(model.scene_module) == 12 and len(model.action_module) == 3
    assert 25e6 < model.num_trainable() < 40e6, model.num_trainable()   # the paper: 30 M
    sizes = {p: make_model("pivot_r", PRESETS[p], 340, 384).num_trainable() for p in PRESETS}
    assert sizes["smoke"] < sizes["cpu"] < sizes["paper"]
    # configs round-trip through the plain dicts that checkpoints store
    assert ModelConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({**paper.to_dict(), "layers": 3})


def test_every_model_of_the_cpu_preset_runs_on_the_benchmarks_batch():
    from pivot_r.bench.model import synthetic_batch

    cpu = PRESETS["cpu"]  # with the perceived target: the batch must name each sample's target object
    for name in MODELS:
        model = make_model(name, cpu, cpu.token_dim, cpu.text_dim).eval()
        batch = synthetic_batch(model.cfg, 2)
        with torch.no_grad():
            assert model.act(batch).shape == (2, 7)
            assert torch.isfinite(model(batch)["loss"])


def test_frozen_inputs_are_normalised_so_the_scene_loss_does_not_depend_on_token_scale():
    torch.manual_seed(0)
    model = make_model("pivot_r", SMALL, TOKEN_DIM, TEXT_DIM).eval()
    batch = make_batch(model.cfg)
    scaled = dict(batch, obs_tokens=batch["obs_tokens"] * 50, waypoint_tokens=batch["waypoint_tokens"] * 50)
    a, b = model(batch), model(scaled)
    assert torch.isclose(a["loss_scene"], b["loss_scene"], rtol=1e-3)
    assert isinstance(model, PIVOTR)
