"""The report as a browser shows it: headless Chromium (Debian's ``chromium`` package).

The page is loaded from disk with a probe script appended (the only change): it lists
the images the browser could not decode and the box of every section. A screenshot of
the whole page is then cut into those boxes: each section must show something (not a
blank band) and each figure must be a picture (not one flat colour). ``.ci/run``
installs the package on a machine without it; elsewhere the test is skipped, saying so.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mocap_calib.core.pipeline import PipelineConfig, calibrate_offline
from mocap_calib.core.static_object import THREE_AXIS_FRAME
from mocap_calib.io.report import write_report
from mocap_calib.io.results import write_result
from mocap_calib.lab.simulate import SimConfig, simulate_session

CHROMIUM = shutil.which('chromium') or shutil.which('chromium-browser')
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no headless browser: Debian's chromium package is not installed "
    '(apt-get install chromium; .ci/run installs it)',
)
SEED = 12  # named seed of the simulated run
WIDTH_PX = 1200
# What works on these machines (no display, no network, run as root).
FLAGS = (
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
    '--hide-scrollbars',
    '--force-device-scale-factor=1',
)
SECTIONS = (
    'Why it failed, and what to do',
    'Quality gates',
    'Errors on the calibration data (paper Table 1 / S2)',
    'Validation (paper Table 3)',
    'Cameras',
    'Cameras and capture volume',
    'Reprojection residuals and coverage per camera',
    'Wand-length error histogram',
    'Wand-length error over time',
    'Reprojection error per camera',
)
PROBE = """<script>
window.addEventListener('load', () => {
  const box = (e) => { const r = e.getBoundingClientRect();
    return [r.left + scrollX, r.top + scrollY, r.right + scrollX, r.bottom + scrollY]; };
  const heads = [...document.querySelectorAll('h2')];
  const sections = heads.map((h, i) => {
    const end = i + 1 < heads.length ? box(heads[i + 1])[1]
                                     : document.getElementById('probe-end').offsetTop;
    const imgs = [];
    for (let e = h.nextElementSibling; e && e.tagName !== 'H2'; e = e.nextElementSibling) {
      if (e.tagName === 'IMG') imgs.push(box(e));
    }
    return {title: h.textContent, top: box(h)[1], bottom: end, images: imgs};
  });
  const broken = [...document.images].filter((i) => !i.complete || i.naturalWidth === 0);
  const out = document.createElement('pre');
  out.id = 'probe';
  out.textContent = JSON.stringify({broken: broken.map((i) => i.alt), sections,
                                    height: document.documentElement.scrollHeight});
  document.body.appendChild(out);
});
</script><div id="probe-end"></div>"""


@pytest.fixture(scope='module')
def failed_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real run that fails its gates: the validation takes' wand lengths given 2 % long
    (a wrong length a user could type), which their error and bias gates refuse."""
    cfg = SimConfig(preset='paper4', static_frames=5, wand_frames=150, validation_frames=60)
    s = simulate_session(cfg, np.random.default_rng(SEED))
    sizes = [(c.width_px, c.height_px) for c in s.rig.cameras]
    result = calibrate_offline(
        s.static.observations,
        s.wand.observations,
        THREE_AXIS_FRAME,
        sizes,
        PipelineConfig(method='airls'),
        validation={
            t.name: (t.observations, 1.02 * float(t.wand_length_mm or 0)) for t in s.validation
        },
    )
    assert not result.published
    assert {g.name for g in result.gates.results if not g.passed} == {
        'max_validation_error_ratio',
        'max_validation_bias_ratio',
    }
    out = tmp_path_factory.mktemp('cal')
    write_result(out, result, inputs={'simulated': SEED}, frame=THREE_AXIS_FRAME)
    return write_report(out, result)


def _chromium(profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    return subprocess.run(
        [CHROMIUM, *FLAGS, f'--user-data-dir={profile}', *args],
        capture_output=True,
        text=True,
        timeout=180,
        check=True,
    )


def test_report_in_chromium_has_no_broken_image_and_shows_every_section(
    failed_report: Path, tmp_path: Path
) -> None:
    page = failed_report.read_text(encoding='utf-8')
    probe = failed_report.parent / 'probe.html'
    probe.write_text(page.replace('</body>', PROBE + '</body>'), encoding='utf-8')
    url = probe.as_uri()
    dom = _chromium(
        tmp_path / 'profile', f'--window-size={WIDTH_PX},1000', '--dump-dom', url
    ).stdout
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, f'the probe did not run: {dom[-500:]}'
    info = json.loads(found.group(1).replace('&quot;', '"').replace('&amp;', '&'))
    assert info['broken'] == []
    sections = {s['title']: s for s in info['sections']}
    assert list(sections) == list(SECTIONS)  # the failure comes first
    shot = tmp_path / 'report.png'
    height = int(info['height'])
    _chromium(
        tmp_path / 'profile',
        f'--window-size={WIDTH_PX},{height}',
        f'--screenshot={shot}',
        url,
    )
    from matplotlib.image import imread

    pixels = imread(shot)[:, :, :3]
    assert pixels.shape[:2] == (height, WIDTH_PX)
    for title, s in sections.items():
        band = pixels[int(s['top']) : int(s['bottom'])]
        assert band.size and float(np.mean(band.min(axis=2) < 0.9)) > 0.005, title  # ink
        for left, top, right, bottom in s['images']:
            img = pixels[int(top) : int(bottom), int(left) : int(right)]
            assert bottom - top > 100 and float(img.std()) > 0.05, title  # a picture
    # the advice (red box) is drawn above the gates table
    why, gates = sections[SECTIONS[0]], sections[SECTIONS[1]]
    assert why['bottom'] <= gates['top']
    box = pixels[int(why['top']) : int(why['bottom'])]
    reddish = (box[:, :, 0] > 0.6) & (box[:, :, 1] < 0.2) & (box[:, :, 2] < 0.2)
    assert reddish.sum() > 100  # the red rule beside the advice
