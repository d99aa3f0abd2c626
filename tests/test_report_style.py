"""Report figures' styles and layout: one colour and marker per controller entry (colour-blind-safe,
swept entries shaded from one hue), and every figure inside its box with no label over another."""

import colorsys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb

from gustctl.report.figures import controller_colors
from gustctl.report.figures.context import controller_styles, group_styles
from gustctl.report.figures.layout import PALETTE
from gustctl.report.results import StudyResults

# Machado, Oliveira & Fernandes (2009), severity 1: linear-RGB simulation of dichromacy.
_CVD = {
    "protanopia": [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
                   [-0.003882, -0.048116, 1.051998]],
    "deuteranopia": [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
                     [-0.011820, 0.042940, 0.968881]],
    "tritanopia": [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602],
                   [0.004733, 0.691367, 0.303900]],
}


def _lab(rgb):
    """sRGB (0-1) -> CIE L*a*b* (D65)."""
    c = np.asarray(rgb, float)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]) @ lin
    xyz /= [0.95047, 1.0, 1.08883]
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def _simulate(rgb, kind):
    c = np.asarray(rgb, float)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    out = np.clip(np.array(_CVD[kind]) @ lin, 0, 1)
    return np.where(out <= 0.0031308, 12.92 * out, 1.055 * out ** (1 / 2.4) - 0.055)


def _results(controllers):
    return StudyResults(path=Path("."), study={"name": "t", "controllers": controllers}, run={}, metrics={},
                        rows=[], failures=[])


#: The issue's example: a P sweep through 500, a fixed P K=500, a plugin PID ki=500, LQR and an MPC sweep.
ENTRIES = ([{"label": f"P gain={k:g}", "name": "proportional", "group": "P", "sweep": {"gain": k}}
            for k in (10.0, 100.0, 500.0)]
           + [{"label": "P K=500", "name": "proportional", "group": "P K=500", "sweep": {}},
              {"label": "PID ki=500", "name": "pid", "group": "PID ki=500", "sweep": {}},
              {"label": "LQR", "name": "lqr", "group": "LQR", "sweep": {}}]
           + [{"label": f"MPC preview={p:g}", "name": "mpc", "group": "MPC", "sweep": {"preview": p}}
              for p in (0.0, 1.0, 2.0, 4.0)])


def test_every_label_has_its_own_colour_and_every_entry_its_own_marker_and_dashes():
    results = _results(ENTRIES)
    styles = controller_styles(results)
    labels = [e["label"] for e in ENTRIES]
    colors = [styles[lab].color for lab in ["none", "optimal", *labels]]
    assert len(set(colors)) == len(colors), "no two labels share a colour"
    assert controller_colors(results) == {lab: st.color for lab, st in styles.items()}
    entries = group_styles(results)
    assert list(entries) == ["P", "P K=500", "PID ki=500", "LQR", "MPC"]
    assert len({st.marker for st in entries.values()}) == 5 and len({str(st.dashes) for st in entries.values()}) == 5
    # The three at 500 (the three oranges) are three different hues.
    hues = {lab: colorsys.rgb_to_hls(*to_rgb(styles[lab].color))[0] for lab in ("P gain=500", "P K=500",
                                                                                  "PID ki=500")}
    assert min(abs(a - b) for i, a in enumerate(hues.values()) for b in list(hues.values())[i + 1:]) > 0.05
    # Stable: the same study gives the same styles; a label keeps its style whatever figure asks.
    assert controller_styles(_results(ENTRIES)) == styles


def test_a_swept_entry_is_shaded_from_one_hue_light_to_dark():
    styles = controller_styles(_results(ENTRIES))
    mpc = [styles[f"MPC preview={p:g}"] for p in (0.0, 1.0, 2.0, 4.0)]
    hls = [colorsys.rgb_to_hls(*to_rgb(st.color)) for st in mpc]
    assert max(h for h, _, _ in hls) - min(h for h, _, _ in hls) < 0.03, "one hue"
    lightness = [lum for _, lum, _ in hls]
    assert lightness == sorted(lightness, reverse=True) and lightness[0] - lightness[-1] > 0.4, "light to dark"
    assert len({st.marker for st in mpc}) == 1 and all(st.swept for st in mpc)
    assert not styles["LQR"].swept and styles["LQR"].marker != mpc[0].marker


@pytest.mark.parametrize("kind", ["normal", *_CVD])
def test_entry_hues_stay_apart_for_colour_blind_readers(kind):
    """The first six entry colours, with the references' blue and black, differ by more than 15 CIE76
    units for normal vision and each simulated dichromacy (markers and dashes tell the rest apart)."""
    colors = ["#0072B2", "#000000", *PALETTE[:6]]
    seen = [_lab(to_rgb(c) if kind == "normal" else _simulate(to_rgb(c), kind)) for c in colors]
    worst = min(np.linalg.norm(a - b) for i, a in enumerate(seen) for b in seen[i + 1:])
    assert worst > 15, f"two of the first six entry colours nearly coincide for {kind} ({worst:.1f})"
