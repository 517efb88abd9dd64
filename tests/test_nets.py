"""m2h_jax.nets: shapes, fast == plain formulation, GRU resets, init, non-negativity, BN modes."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from m2h_jax import nets
from m2h_jax.nets import convt, layers, modules

CFG = nets.preset("smoke")
# rbg keys: XLA:CPU compiles threefry (the default PRNG) very slowly, and init draws many arrays.
KEY = jax.random.key(0, impl="rbg")
RNG = np.random.default_rng(0)


def _normal(shape: tuple[int, ...], scale: float = 1.0) -> jax.Array:
    return jnp.asarray(RNG.standard_normal(shape).astype(np.float32) * scale)


def _rel_err(a: jax.Array, b: jax.Array) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


def _trees_close(a: object, b: object, tol: float = 1e-5) -> None:
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert x.shape == y.shape
        assert _rel_err(x, y) < tol, _rel_err(x, y)


# ----------------------------------------------------------------------------- primitives


@pytest.mark.parametrize(
    ("h", "c", "o", "k", "s", "p", "mode"),
    [
        (32, 33, 8, 4, 2, 1, "scatter"),  # U-Net down layer
        (8, 16, 8, 4, 2, 1, "gather"),
        (2, 8, 8, 4, 2, 1, "auto"),  # bottleneck (1x1 output)
        (32, 32, 8, 3, 1, 1, "scatter"),  # f_R
        (31, 8, 8, 4, 2, 0, "auto"),  # E_V conv1 (odd input)
        (36, 3, 8, 8, 4, 0, "gather"),  # E_V conv0
        (7, 8, 8, 2, 1, 0, "scatter"),
        (6, 8, 5, 1, 1, 0, "auto"),
        (2, 8, 8, 4, 2, 1, "im2col"),  # bottleneck: only the central 2x2 taps see input
        (4, 8, 8, 4, 2, 1, "im2col"),  # down3 (2x2 output)
        (8, 8, 8, 4, 2, 1, "im2col"),  # down2 (4x4 output)
        (5, 8, 8, 3, 1, 1, "im2col"),
        (9, 3, 8, 8, 4, 0, "im2col"),  # odd size, no padding
        (3, 8, 8, 2, 1, 0, "im2col"),
    ],
)
def test_conv_fast_equals_plain(h: int, c: int, o: int, k: int, s: int, p: int, mode: str) -> None:
    x, w = _normal((2, h, h, c)), _normal((k, k, c, o), 1 / np.sqrt(k * k * c))
    fast = lambda x, w: layers.conv2d_fast(x, w, s, p, mode)
    plain = lambda x, w: layers.conv2d_plain(x, w, s, p)
    _check_fast_vs_plain(fast, plain, x, w)


def _check_fast_vs_plain(fast, plain, x: jax.Array, w: jax.Array) -> None:
    @jax.jit
    def both(x: jax.Array, w: jax.Array) -> tuple:
        y, vjp_p = jax.vjp(plain, x, w)
        g = jnp.sin(jnp.arange(y.size, dtype=jnp.float32)).reshape(y.shape)  # any cotangent
        yf, vjp_f = jax.vjp(fast, x, w)
        return y, yf, vjp_p(g), vjp_f(g)

    y, yf, gp, gf = both(x, w)
    assert _rel_err(yf, y) < 1e-5
    _trees_close(gf, gp)


@pytest.mark.parametrize(("h", "w"), [(1, 1), (1, 2), (2, 2), (2, 3), (4, 4), (5, 6), (8, 8)])
@pytest.mark.parametrize("vjp", ["small", "large"])
def test_conv_transpose_fast_equals_plain(h: int, w: int, vjp: str) -> None:
    x, k = _normal((3, h, w, 6)), _normal((4, 4, 6, 5))
    assert convt.conv_transpose4x4s2_plain(x, k).shape == (3, 2 * h, 2 * w, 5)
    fast = {"small": convt._convT_small, "large": convt._convT_large}[vjp]
    _check_fast_vs_plain(fast, convt.conv_transpose4x4s2_plain, x, k)
    # the public entry point picks one of the two by map size
    _check_fast_vs_plain(
        convt.conv_transpose4x4s2_fast, convt.conv_transpose4x4s2_plain, x, k
    )


def test_conv_transpose_taps_skip_only_cropped_products() -> None:
    assert len(convt._convT_taps(1, 1)) == 4  # a 1x1 map reaches the output by 4 taps
    assert len(convt._convT_taps(2, 2)) == 16
    rows = {(t[0], t[4], t[5]) for t in convt._convT_taps(3, 3)}
    assert rows == {(0, 0, 2), (1, 0, 3), (2, 0, 3), (3, 1, 3)}


def test_conv_transpose_matches_torch() -> None:
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, 3, 4, 5)).astype(np.float32)  # NHWC
    w = rng.standard_normal((5, 7, 4, 4)).astype(np.float32)  # torch [in, out, kh, kw]
    ref = torch.nn.functional.conv_transpose2d(
        torch.from_numpy(x.transpose(0, 3, 1, 2)), torch.from_numpy(w), stride=2, padding=1
    ).numpy().transpose(0, 2, 3, 1)
    kernel = jnp.asarray(convt.torch_convT_to_flax(w))
    ours = convt.conv_transpose4x4s2_fast(jnp.asarray(x), kernel)
    assert _rel_err(ours, ref) < 1e-5


def test_space_to_depth_round_trip() -> None:
    x = _normal((2, 8, 6, 3))
    np.testing.assert_array_equal(layers.depth_to_space(layers.space_to_depth(x, 2), 2), x)


# ----------------------------------------------------------------------------- separators


def _spec(shape: tuple[int, ...], seed: int = 1) -> jax.Array:
    return jnp.asarray(np.random.default_rng(seed).uniform(0.0, 3.0, shape).astype(np.float32))


def test_unet_fast_equals_plain_forward_and_gradients() -> None:
    # Three levels keep compiles short; decoder inputs 4x4..16x16 take the gather-form VJP.
    _check_unet_fast_vs_plain(CFG.replace(unet_widths=(8, 16, 16)), train=True)


def test_unet_fast_equals_plain_all_levels_running_stats() -> None:
    # All five levels: the 1x1 / 2x2 maps take the per-tap and im2col forms. Running-statistics
    # BN: with batch statistics over the 4 values of a 1x1 map the gradients are too
    # ill-conditioned to compare two float32 summation orders (plain vs the old fast form
    # differ by ~1e-2 there too).
    _check_unet_fast_vs_plain(CFG.replace(unet_widths=(8, 8, 16, 16, 16)), train=False)


def _check_unet_fast_vs_plain(cfg: nets.NetConfig, train: bool) -> None:
    mix, cls = _spec((4, 512, 32, 2)), jnp.array([0, 3, 10, 11])
    variables = nets.BinauralSeparator(cfg).init(KEY, mix, cls, train=False)

    def loss(params: dict, impl: str) -> tuple[jax.Array, jax.Array]:
        v = {"params": params, "batch_stats": variables["batch_stats"]}
        f_b = nets.BinauralSeparator(cfg.replace(impl=impl))
        mask, _ = f_b.apply(v, mix, cls, train=train, mutable=["batch_stats"])
        return jnp.mean(jnp.abs(nets.apply_mask(mask, mix) - 1.0)), mask

    grad = jax.value_and_grad(loss, has_aux=True)
    ((lf, mf), gf), ((lp, mp), gp) = jax.jit(
        lambda p: (grad(p, "fast"), grad(p, "plain"))
    )(variables["params"])
    assert _rel_err(mf, mp) < 1e-5
    assert _rel_err(lf, lp) < 1e-5
    _trees_close(gf, gp, tol=1e-4)  # through a U-Net with batch-statistics BN


@pytest.mark.parametrize("b", [1, 7])
def test_separator_shapes_and_non_negativity(b: int) -> None:
    mix, cls = _spec((b, 512, 32, 2)), jnp.arange(b) % 12
    f_b = nets.BinauralSeparator(CFG)
    f_m = nets.MonauralPredictor(CFG)
    f_r = nets.AcousticMemoryRefiner(CFG)

    @jax.jit
    def run(mix: jax.Array, cls: jax.Array) -> tuple:
        vb = f_b.init(KEY, mix, cls, train=False)
        mask = f_b.apply(vb, mix, cls, train=False)
        bin_sep = nets.apply_mask(mask, mix)
        vm = f_m.init(KEY, bin_sep, train=False)
        mono = f_m.apply(vm, bin_sep, train=False)
        vr = f_r.init(KEY, mono, mono, train=False)
        refined, _ = f_r.apply(vr, mono, mono, train=True, mutable=["batch_stats"])
        return mask, mono, refined, vr

    mask, mono, refined, vr = run(mix, cls)
    assert mask.shape == (b, 512, 32, 2) and bool(jnp.all(mask >= 0))
    assert mono.shape == (b, 512, 32) and bool(jnp.all(mono >= 0))
    assert refined.shape == (b, 512, 32)
    assert vr["params"]["conv0"]["conv"]["kernel"].shape == (3, 3, 32, CFG.refiner_width)


def test_residual_refiner_starts_as_identity_and_learns() -> None:
    """refiner_residual: an untrained f_R returns M~_t exactly (whatever M''_{t-1} is), the
    orig f_R does not, and an L1 step toward M^G moves the residual one off the identity."""
    mono, prev, target = (_spec((4, 512, 32, 1), seed)[..., 0] for seed in (1, 2, 3))
    res = nets.AcousticMemoryRefiner(CFG.replace(refiner_residual=True))
    orig = nets.AcousticMemoryRefiner(CFG)
    v = res.init(KEY, mono, prev, train=False)
    assert jax.tree.structure(v) == jax.tree.structure(orig.init(KEY, mono, prev, train=False))
    assert not bool(jnp.any(v["params"]["conv1"]["conv"]["kernel"]))
    out, _ = res.apply(v, mono, prev, train=True, mutable=["batch_stats"])
    np.testing.assert_array_equal(np.asarray(out), np.asarray(mono))
    vo = orig.init(KEY, mono, prev, train=False)  # same conv0 draw, a random conv1
    np.testing.assert_array_equal(vo["params"]["conv0"]["conv"]["kernel"],
                                  v["params"]["conv0"]["conv"]["kernel"])  # fmt: skip
    out_orig, _ = orig.apply(vo, mono, prev, train=True, mutable=["batch_stats"])
    assert float(jnp.abs(out_orig - mono).mean()) > 0.1 * float(mono.mean())

    def loss(params: dict) -> jax.Array:
        y, _ = res.apply({**v, "params": params}, mono, prev, train=True, mutable=["batch_stats"])
        return jnp.abs(y - target).mean()

    l0, g = jax.value_and_grad(loss)(v["params"])
    assert float(jnp.abs(g["conv1"]["conv"]["kernel"]).max()) > 0
    step = jax.tree.map(lambda p, d: p - 1e-3 * jnp.sign(d), v["params"], g)
    assert float(loss(step)) < float(l0)


def test_batch_norm_modes_are_explicit() -> None:
    mix, cls = _spec((3, 512, 32, 2)), jnp.array([0, 1, 2])
    f_b = nets.BinauralSeparator(CFG)

    @jax.jit
    def run() -> tuple:
        v = f_b.init(KEY, mix, cls, train=False)
        _, upd = f_b.apply(v, mix, cls, train=True, mutable=["batch_stats"])
        full = f_b.apply(v, mix, cls, train=False)
        single = f_b.apply(v, mix[:1], cls[:1], train=False)
        return v, upd, full, single

    v, upd, full, single = run()
    moved = jax.tree_util.tree_map(lambda a, b: float(jnp.max(jnp.abs(a - b))),
                                   upd["batch_stats"], v["batch_stats"])
    assert max(jax.tree_util.tree_leaves(moved)) > 0  # train mode updates running stats
    # Eval mode uses running stats: an example's output does not depend on its batch-mates.
    assert _rel_err(single, full[:1]) < 1e-5
    with pytest.raises(TypeError):
        f_b.apply(v, mix, cls)  # train= is required


@pytest.mark.parametrize("slope", [0.0, 0.2])
def test_fused_batch_norm_act_equals_flax(slope: float) -> None:
    x = _normal((6, 5, 4, 7), 2.0) + 1.5
    scale, bias = _normal((7,)) + 1.0, _normal((7,))
    state = {"mean": _normal((7,)), "var": jnp.exp(_normal((7,)))}
    variables = {"params": {"bn": {"scale": scale, "bias": bias}}, "batch_stats": {"bn": state}}

    class Net(nn.Module):
        impl: str
        train: bool

        @nn.compact
        def __call__(self, x: jax.Array) -> jax.Array:
            return modules.batch_norm_act(self.train, 0.9, 1e-5, slope, self.impl, "bn")(x)

    for impl in ("fast", "plain"):  # one variable tree, the one flax's BatchNorm makes
        tree = jax.tree.map(jnp.shape, Net(impl, True).init(KEY, x))
        assert tree == jax.tree.map(jnp.shape, variables)

    def run(impl: str, train: bool) -> tuple:
        def f(x: jax.Array, p: dict) -> tuple:
            y, upd = Net(impl, train).apply({**variables, "params": p}, x, mutable=["batch_stats"])
            return jnp.sum(jnp.sin(3 * y)), (y, upd)

        (_, (y, upd)), g = jax.value_and_grad(f, (0, 1), has_aux=True)(x, variables["params"])
        return y, upd, g

    for train in (True, False):
        yf, uf, gf = jax.jit(run, static_argnums=(0, 1))("fast", train)
        yp, up, gp = jax.jit(run, static_argnums=(0, 1))("plain", train)
        assert _rel_err(yf, yp) < 1e-6
        _trees_close(uf, up, tol=1e-6)  # running statistics (unchanged in eval mode)
        _trees_close(gf, gp, tol=1e-5)  # d/dx, d/dscale, d/dbias
        assert bool(jnp.any(yf < 0)) == (slope > 0)
    moved = jax.jit(run, static_argnums=(0, 1))("fast", True)[1]["batch_stats"]["bn"]["mean"]
    assert float(jnp.max(jnp.abs(moved - state["mean"]))) > 1e-3


def test_class_input_modes() -> None:
    cls = jnp.array([0, 11])
    orig = nets.class_planes(cls, (32, 32), CFG)
    assert orig.shape == (2, 32, 32, 1) and float(orig[1, 5, 7, 0]) == 12.0
    hot = nets.class_planes(cls, (32, 32), CFG.replace(class_input="one_hot"))
    assert hot.shape == (2, 32, 32, 12) and float(hot[1, 0, 0, 11]) == 1.0


def test_kaiming_init_scale() -> None:
    w = layers.kaiming_normal(2.0)(KEY, (4, 4, 64, 256))
    np.testing.assert_allclose(float(jnp.std(w)), 2.0 / np.sqrt(16 * 64), rtol=0.02)
    wt = layers.kaiming_normal(1.0, transposed=True)(KEY, (4, 4, 256, 32))
    np.testing.assert_allclose(float(jnp.std(wt)), 1.0 / np.sqrt(16 * 32), rtol=0.02)
    assert abs(layers.ORIG_GAIN_LEAKY - 0.8269) < 1e-3
    assert abs(layers.ORIG_GAIN_RELU - 0.8165) < 1e-3


def test_kaiming_init_draws_the_same_numbers_flat_and_jitted() -> None:
    """Drawn flat (fast to compile), the kernel is bit for bit the shaped draw scaled, op by op
    and inside jit (the parameter inits are jitted: rl/pretrain.py, rl/rollout.py)."""
    init = layers.kaiming_normal(0.8)
    for shape in [(3, 3, 8, 16), (4, 4, 33, 8), (7, 3)]:
        fan_in = float(np.prod(shape[:-1]))
        shaped = np.float32(0.8 / np.sqrt(fan_in)) * jax.random.normal(KEY, shape)
        np.testing.assert_array_equal(np.asarray(init(KEY, shape)), np.asarray(shaped))
        jitted = jax.jit(lambda k, s=shape: init(k, s))(KEY)
        np.testing.assert_array_equal(np.asarray(jitted), np.asarray(shaped))


# ----------------------------------------------------------------------------- controller


@pytest.mark.parametrize("b", [1, 7])
def test_encoder_and_policy_shapes(b: int) -> None:
    t = 2
    pol = nets.Move2HearPolicy(CFG)
    args = (
        jnp.zeros((b, CFG.gru_hidden)),
        jnp.asarray(RNG.integers(0, 256, (t, b, 128, 128, 3), dtype=np.uint8)),
        _spec((t, b, 512, 32, 2)),
        _spec((t, b, 512, 32), 2),
        _spec((t, b, 512, 32), 3),
        jnp.zeros((t, b), bool),
    )
    v, (h, logits, value) = jax.jit(lambda *a: (v := pol.init(KEY, *a), pol.apply(v, *a)))(*args)
    assert h.shape == (b, CFG.gru_hidden)
    assert logits.shape == (t, b, 3) and value.shape == (t, b)
    p = v["params"]
    assert p["E_V"]["cnn"]["fc"]["kernel"].shape == (12 * 12 * CFG.enc_channels[2], CFG.embed)
    assert p["E_B"]["cnn"]["fc"]["kernel"].shape == (CFG.enc_channels[2], CFG.embed)
    e = jax.eval_shape(nets.VisualEncoder(CFG).apply, {"params": p["E_V"]}, args[1][0])
    assert e.shape == (b, CFG.embed)


def test_gru_resets_where_episode_starts() -> None:
    t, b, d = 6, 4, 5
    ac = nets.ActorCritic(CFG)
    feats, h0 = _normal((t, b, d)), _normal((b, CFG.gru_hidden))
    start = jnp.zeros((t, b), bool).at[3, 1].set(True).at[0, 2].set(True)
    v = jax.jit(ac.init)(KEY, h0, feats, start)
    apply = jax.jit(ac.apply)
    _, logits, value = apply(v, h0, feats, start)
    # Env 1 restarts at step 3: from there it equals a fresh run on steps 3.. with h = 0.
    _, l_fresh, v_fresh = apply(v, jnp.zeros_like(h0), feats[3:], jnp.zeros((t - 3, b), bool))
    np.testing.assert_allclose(logits[3:, 1], l_fresh[:, 1], atol=1e-6)
    np.testing.assert_allclose(value[3:, 1], v_fresh[:, 1], atol=1e-6)
    # Env 2 restarts at step 0: h0 is ignored.
    _, l_zero, _ = apply(v, jnp.zeros_like(h0), feats, jnp.zeros((t, b), bool))
    np.testing.assert_allclose(logits[:, 2], l_zero[:, 2], atol=1e-6)
    # Env 0 never restarts: h0 matters.
    assert not np.allclose(logits[:3, 0], l_zero[:3, 0])


def test_actor_orthogonal_init_gain() -> None:
    cfg = nets.preset("smoke", gru_hidden=64)
    ac = nets.ActorCritic(cfg)
    v = ac.init(KEY, jnp.zeros((2, 64)), jnp.zeros((1, 2, 8)), jnp.zeros((1, 2), bool))
    w = np.asarray(v["params"]["actor"]["kernel"])  # [64, 3]
    np.testing.assert_allclose(w.T @ w, nets.policy.ACTOR_GAIN**2 * np.eye(3), atol=1e-8)
    np.testing.assert_array_equal(v["params"]["actor"]["bias"], 0.0)
    wc = np.asarray(v["params"]["critic"]["kernel"])
    np.testing.assert_allclose(wc.T @ wc, np.eye(1), atol=1e-5)


def test_visual_encoder_refuses_too_small_views_clearly():
    with pytest.raises(ValueError, match="at least 36 x 36 pixels"):
        nets.VisualEncoder(nets.preset("smoke")).init(
            jax.random.key(0, impl="rbg"), jnp.zeros((1, 32, 32, 3), jnp.uint8)
        )


def test_impl_choice_is_made_by_the_backend_and_overridable() -> None:
    from m2h_jax.config import hash_view

    assert layers.choose_impl("auto") == ("fast" if jax.default_backend() == "cpu" else "plain")
    assert layers.choose_impl("plain") == "plain" and layers.choose_impl("fast") == "fast"
    # auto is hashed as fast (the default before it existed): run folders stay where they were
    assert hash_view(nets.NetConfig())["impl"] == "fast"
    assert hash_view(nets.NetConfig(impl="plain"))["impl"] == "plain"


def test_scatter_conv_backward_in_batch_chunks_equals_plain(monkeypatch) -> None:
    """A gradient matrix over D_MAX_BYTES is built per batch chunk (memory-bounded), with the
    same gradients; 6 padded 8x8 examples, 9 taps of 5 outputs: 11.5 KB each, 3 chunks of 2."""
    monkeypatch.setattr(layers, "D_MAX_BYTES", 25_000)
    assert layers._batch_chunks(6, 8 * 8 * 9 * 5 * 4) == 3
    x, w = _normal((6, 6, 6, 4)), _normal((3, 3, 4, 5), 1 / 6)
    fast = lambda x, w: layers.conv2d_fast(x, w, 1, 1, "scatter")
    plain = lambda x, w: layers.conv2d_plain(x, w, 1, 1)
    _check_fast_vs_plain(fast, plain, x, w)


def test_mono_mask_output_scales_the_magnitude_output() -> None:
    """nets.mono_output="mask": the same U-Net's output times B~'s ear-mean magnitude, so a
    mask of ones passes the ear-mean through."""
    bin_sep = jnp.abs(_spec((2, 512, 32, 2)))
    cfg_mask = CFG.replace(mono_output="mask", impl="plain")
    f_mag, f_mask = nets.MonauralPredictor(CFG.replace(impl="plain")), nets.MonauralPredictor(
        cfg_mask)
    v = f_mag.init(KEY, bin_sep, train=False)
    raw = f_mag.apply(v, bin_sep, train=False)
    masked = f_mask.apply(v, bin_sep, train=False)
    want = raw * jnp.mean(bin_sep, axis=-1)
    np.testing.assert_allclose(np.asarray(masked), np.asarray(want), rtol=1e-6, atol=1e-7)
    assert float(jnp.max(jnp.abs(masked - raw))) > 0.0
