"""The episode viewer: one static ``index.html`` beside the media of the ``media`` suite.

:func:`write_viewer` writes, into the media folder (``<eval out>/media/``):

* ``ep<i>_si_sdr.png``: the per-step SI-SDR of episode ``i``, every method on one plot;
* ``index.html``: a summary table (start -> final SI-SDR per episode and method), then per
  episode the SI-SDR plot and one column per method with its top-down trajectory, its
  egocentric views (the animated GIF and the step-by-step contact sheet) and four audio
  players (mixture at the start and the end pose, predicted and true target).

The page is self-contained: plain HTML with an inline style sheet and one line of inline
JavaScript (starting a player pauses the others); every image and sound is referenced by a
path relative to the page, nothing over the network, so the folder can be copied or opened
from disk (``file://``) as it is.
"""

from __future__ import annotations

import html
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import quote

import numpy as np

from m2h_jax.config.catalog import class_names as all_class_names
from m2h_jax.files import atomic_write_text
from m2h_jax.report.media import EpisodeMedia, EpisodeRecord
from m2h_jax.report.plots import plot_step_curves

# The four sounds of one episode: (EpisodeMedia field, label on the page).
AUDIO = (
    ("mix_start_wav", "mixture at the start pose"),
    ("mix_end_wav", "mixture at the end pose"),
    ("pred_wav", "predicted target M''<sub>T</sub>"),
    ("target_wav", "true target"),
)

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1600px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; } h3 { margin: 0.2em 0; }
p.note { color: #555; max-width: 70em; }
table.summary { border-collapse: collapse; }
table.summary td, table.summary th { border: 1px solid #ccc; padding: 0.25em 0.6em; }
section.episode { border-top: 2px solid #888; }
div.methods { display: grid; grid-template-columns: repeat(auto-fit, minmax(380px, 1fr));
              gap: 1em; align-items: start; }
div.method { border: 1px solid #ccc; border-radius: 6px; padding: 0.6em; background: #fafafa; }
div.method img { max-width: 100%; height: auto; display: block; margin: 0.4em 0; }
table.audio td { padding: 0.15em 0.4em; vertical-align: middle; }
audio { width: 260px; height: 32px; }
.warn { color: #b00; }
"""

# Starting one player pauses every other one (the only script of the page).
_SCRIPT = (
    "document.addEventListener('play', e => document.querySelectorAll('audio')"
    ".forEach(a => { if (a !== e.target) a.pause(); }), true);"
)


def _href(path: Path, folder: Path) -> str:
    """``path`` relative to the page in ``folder``, URL-quoted (no scheme: a local file)."""
    return quote(Path(os.path.relpath(path, folder)).as_posix())


def _class_name(c: int, names: Sequence[str]) -> str:
    return names[c] if 0 <= c < len(names) else f"class {c}"


def _same_episode(a: EpisodeRecord, b: EpisodeRecord) -> bool:
    """The same scene, sources and start pose (every method should see the same episodes)."""
    return (
        a.scene == b.scene
        and np.array_equal(a.src_nodes, b.src_nodes)
        and np.array_equal(a.src_classes, b.src_classes)
        and int(a.nodes[0]) == int(b.nodes[0])
        and int(a.headings[0]) == int(b.headings[0])
    )


def _moves(rec: EpisodeRecord) -> int:
    """Steps that changed the node (translations; turns and stops do not count)."""
    nodes = np.asarray(rec.nodes)
    return int(np.sum(nodes[1:] != nodes[:-1]))


def _method_column(name: str, rec: EpisodeRecord, med: EpisodeMedia, folder: Path) -> str:
    """One method's card of an episode: SI-SDR, trajectory, views, the four players."""
    sdr = np.asarray(rec.si_sdr_per_step, np.float64)
    alt = html.escape(name, quote=True)
    parts = [
        '<div class="method">',
        f"<h3>{html.escape(name)}</h3>",
        f"<div>SI-SDR {sdr[0]:.2f} &rarr; <b>{sdr[-1]:.2f} dB</b> over {rec.num_steps} "
        f"steps ({_moves(rec)} moves)</div>",
        f'<img src="{_href(med.trajectory_png, folder)}" alt="trajectory, {alt}">',
    ]
    for path, what in ((med.views_gif, "animated"), (med.views_strip, "step by step")):
        if path is not None:
            parts.append(f'<img src="{_href(path, folder)}" '
                         f'alt="egocentric views ({what}), {alt}">')  # fmt: skip
    rows = [
        f'<tr><td>{label}</td><td><audio controls preload="metadata" '
        f'src="{_href(getattr(med, field), folder)}"></audio></td></tr>'
        for field, label in AUDIO
    ]
    parts += ['<table class="audio">', *rows, "</table>", "</div>"]
    return "\n".join(parts)


def write_viewer(
    folder: str | Path,
    episodes: Mapping[str, Sequence[tuple[EpisodeRecord, EpisodeMedia]]],
    title: str = "Episode viewer",
    class_names: Sequence[str] | None = None,
) -> Path:
    """Write ``folder/index.html`` (and the per-episode SI-SDR plots) for ``episodes``:
    method name -> its ``(record, media)`` per episode, episode ``i`` of every method being
    the same draw (as ``Runner.record`` gives them); the page links the media by paths relative
    to ``folder``. Returns the page's path."""
    folder = Path(folder)
    names = class_names if class_names is not None else all_class_names()
    methods = list(episodes)
    counts = {len(v) for v in episodes.values()}
    if len(counts) > 1:
        raise ValueError(f"write_viewer: methods have different episode counts {sorted(counts)}")
    n = counts.pop() if counts else 0
    head = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_STYLE}</style>",
        f"<script>{_SCRIPT}</script>",
        "</head><body>",
        f"<h1>{html.escape(title)}</h1>",
        '<p class="note">Every method runs the same episodes (scene, sources, start pose). '
        "Source 0 is the target (red star on the plan); poses are coloured by that step's "
        "SI-SDR. Sounds: 16 kHz, 1 s; the two mixtures share one gain and the predicted and "
        "true target share another (per method), so loudness differences inside a pair are "
        "real. The mixtures are binaural (headphones); the targets are mono.</p>",
    ]
    # Summary: start -> final SI-SDR of every episode and method.
    summary = ["<table class=\"summary\"><tr><th>episode</th>",
               *[f"<th>{html.escape(m)}</th>" for m in methods], "</tr>"]  # fmt: skip
    for i in range(n):
        summary.append(f'<tr><td><a href="#ep{i}">episode {i}</a></td>')
        for m in methods:
            sdr = np.asarray(episodes[m][i][0].si_sdr_per_step, np.float64)
            summary.append(f"<td>{sdr[0]:.2f} &rarr; {sdr[-1]:.2f} dB</td>")
        summary.append("</tr>")
    summary.append("</table>")
    body = []
    for i in range(n):
        first = episodes[methods[0]][i][0]
        src = [_class_name(int(c), names) for c in np.asarray(first.src_classes)]
        curve = plot_step_curves(
            folder / f"ep{i}_si_sdr.png",
            {m: episodes[m][i][0].si_sdr_per_step for m in methods},
            title=f"episode {i}: SI-SDR per step",
            size=(6.0, 3.2),
        )
        body += [
            f'<section class="episode" id="ep{i}">',
            f"<h2>Episode {i}: scene {first.scene}; target {html.escape(src[0])}; "
            f"distractor{'s' if len(src) > 2 else ''} {html.escape(', '.join(src[1:]))}</h2>",
        ]
        if not all(_same_episode(first, episodes[m][i][0]) for m in methods):
            body.append('<p class="warn">The methods did not see the same episode here '
                        "(scene, sources or start pose differ).</p>")  # fmt: skip
        body += [
            f'<img src="{_href(curve, folder)}" alt="SI-SDR per step, episode {i}">',
            '<div class="methods">',
            *[_method_column(m, *episodes[m][i], folder) for m in methods],
            "</div></section>",
        ]
    page = "\n".join([*head, *summary, *body, "</body></html>", ""])
    return atomic_write_text(folder / "index.html", page)
