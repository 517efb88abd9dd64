"""The episode viewer (m2h_jax.report.viewer) built by the media suite from a smoke evaluation
on the fixture world: every file the page references exists, 4 players per method and
episode, every WAV is 16 kHz, 1 s and not silent, nothing is fetched over the network; and
(slow) headless Chromium renders it to a screenshot that is not blank."""

from __future__ import annotations

import importlib.util
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import jax
import numpy as np
import pytest
import soundfile as sf
from PIL import Image
from test_train_policy import NET, SMOKE, world  # noqa: F401  (module fixture)

from m2h_jax.agents.policies import Policy, heuristic
from m2h_jax.config import load_config
from m2h_jax.eval import parts as P
from m2h_jax.eval import runner as R
from m2h_jax.eval import suite as S
from m2h_jax.eval.options import EvalOptions
from m2h_jax.eval.session import Evaluation
from m2h_jax.rl import cyclic, learners

jax.config.update("jax_compilation_cache_dir", "/tmp/m2h_jax_test_cache")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

EPISODES = 2
ROOT = Path(__file__).resolve().parents[1]


class _Refs(HTMLParser):
    """Every tag and its src / href of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.refs: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        self.refs += [v for k, v in attrs if k in ("src", "href", "poster", "data") and v]


@pytest.fixture(scope="module")
def page(world, tmp_path_factory):  # noqa: F811
    """media/index.html of the media suite on Move2Hear (untrained) and Stand In-Place."""
    banks, seps = world
    cfg = load_config(None, SMOKE)
    spec = learners.spec_from_config(cfg, "near", NET)
    st = cyclic.init_train_state(jax.random.PRNGKey(3), spec, seps, banks)
    methods = [
        S.Method("move2hear", Policy(NET), {"pi": st.policy.params}, st.refiner, spec),
        S.Method("stand", heuristic("stand", NET), {}, st.refiner, spec),
    ]
    opts = EvalOptions(env="near", split="test", preset="smoke", media_episodes=EPISODES)
    out = tmp_path_factory.mktemp("eval")
    ev = Evaluation(opts, cfg, seps, banks, banks, methods, R.Runner(seps, banks, 2, 7), out,
                    "", {"wall_s": {}}, time.perf_counter())  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(P, "scene_room_kinds", lambda cfg, split: None)  # the fixture has no bake
        P.media_suite(ev)
    return out / "media" / "index.html", len(methods)


def test_page_references_only_local_files_that_exist(page):
    index, n_methods = page
    text = index.read_text()
    refs = _Refs()
    refs.feed(text)
    assert refs.tags.count("audio") == 4 * n_methods * EPISODES
    # per method: plan, views GIF, views sheet; per episode: the SI-SDR curve
    assert refs.tags.count("img") == (3 * n_methods + 1) * EPISODES
    for ref in refs.refs:
        u = urlparse(ref)
        assert not u.scheme and not u.netloc, ref  # no http(s)://, //host, data: or file:
        if ref.startswith("#"):
            assert f'id="{ref[1:]}"' in text, ref
            continue
        assert (index.parent / unquote(u.path)).is_file(), ref
    assert "://" not in text and "@import" not in text and "url(" not in text
    assert "did not see the same episode" not in text  # the methods' episodes are one draw
    for ref in refs.refs:
        if ref.endswith((".png", ".gif")):
            with Image.open(index.parent / unquote(ref)) as im:
                assert im.size[0] > 100, ref


def test_every_wav_is_one_second_at_16k_and_not_silent(page):
    index, _ = page
    refs = _Refs()
    refs.feed(index.read_text())
    wavs = [index.parent / unquote(r) for r in refs.refs if r.endswith(".wav")]
    assert len(wavs) == len(set(wavs)) == refs.tags.count("audio")
    for p in wavs:
        x, sr = sf.read(p, dtype="float64")
        assert sr == 16000 and x.shape[0] == 16000, p
        assert np.sqrt(np.mean(x**2)) > 1e-3, p


def _screenshot_module():
    path = ROOT / "scripts" / "viewer_screenshot.py"
    spec = importlib.util.spec_from_file_location("viewer_screenshot", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_page_renders_in_headless_chromium(page):
    shot = _screenshot_module()
    if shot.find_browser() is None:
        pytest.skip("no Chromium on PATH (Debian: apt-get install -y chromium)")
    index, _ = page
    png = shot.screenshot(index, index.parent / "screenshot.png")
    with Image.open(png) as im:
        rgb = np.asarray(im.convert("RGB")).astype(np.float64)
    assert rgb.shape[1] == 1400
    # Not blank: the plans, views and curves give many colours and a spread of intensities.
    assert rgb.std() > 20 and len(np.unique(rgb.reshape(-1, 3), axis=0)) > 500
