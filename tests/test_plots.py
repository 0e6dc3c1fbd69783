"""flexcontact.plots: every figure function draws a real PNG from synthetic runs.

The inputs are written by hand (a tip on the report's circle clipped by the floor and
the wall, a decaying V, a torque, shaded phases), so no simulation runs. Each PNG is
checked from its bytes: the signature and the IHDR size (against the figure size at
120 dpi, which ``bbox_inches="tight"`` may trim or, with a note below, extend), the
decoded pixels (not blank: their variance, the share of non-white pixels, the colour of
the drawn data) and the file's mode under the umask.
"""

import os
import stat
import struct
import zlib
from types import SimpleNamespace

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

import flexcontact.plots as plots
from flexcontact.control import Circle

DPI = 120
PERIOD = 10.0
T = np.linspace(0.0, 2 * PERIOD, 2001)
H = float(T[1] - T[0])
ANGLE = 2 * np.pi * T / PERIOD + np.pi / 2
P_D = np.column_stack([0.7 + 0.5 * np.cos(ANGLE), 0.5 * np.sin(ANGLE)])
TIP = np.column_stack([np.minimum(P_D[:, 0], 0.7), np.maximum(P_D[:, 1], 0.0)])
V = 0.5 * np.exp(-0.8 * (T % PERIOD)) + 1e-6
U = np.column_stack([3 * np.sin(ANGLE), np.cos(3 * ANGLE)])
TAUS = [2.0, 12.0]
PATH = {"type": "Circle", "centre": [0.7, 0.0], "radius": 0.5, "period": PERIOD,
        "phase": np.pi / 2}


def _modes():
    """Per round: free to 2 s, transition (before, after the impact) to 3 s,
    constrained to 6 s, release to 6.5 s, free after."""
    tr = T % PERIOD
    mode = np.select([tr < 2.0, tr < 2.3, tr < 3.0, tr < 6.0, tr < 6.5], [0, 1, 2, 3, 4], 0)
    phase = np.cumsum(np.r_[0, np.diff(mode) != 0])
    return mode, phase


def _traj():
    mode, phase = _modes()
    q = np.column_stack([TIP[:, 1], 0.7 - TIP[:, 0]])
    q_d = np.column_stack([P_D[:, 1], 0.7 - P_D[:, 0]])
    q_star = q_d - 0.01 * (mode == 1)[:, None]
    lam_d = np.where((mode == 3)[:, None], [2.0, 0.0], 0.0)
    impulses = np.zeros((len(T), 2))
    impulses[mode == 3, 0] = 2.1 * H
    records = {"p_d": P_D, "V": V, "q_star": q_star, "q_d": q_d, "q": q, "mode": mode,
               "phase": phase, "lambda_d": lam_d}
    return SimpleNamespace(t=T, u=U, impulses=impulses, records=records, h=H, save_every=1)


TRANSITIONS = [{"constraints": [1], "tau0": tau, "round": i + 1, "V_tau0": 1e-3 * (i + 1),
                "first_impact": tau + 0.3, "end": tau + 1.0} for i, tau in enumerate(TAUS)]
ROUNDS = [{"round": k, "max_abs_u": [3.0 - 0.5 * k, 1.0 + 0.25 * k]} for k in (1, 2, 3)]
NOTE = "a note below the figure"


def _cases():
    traj = _traj()
    y, y_star = TIP[:, 1], traj.records["q_star"][:, 0]
    return {  # name -> (figure, figsize in inches, has a note)
        "figure_1": (lambda: plots.figure_1(
            T, TIP, P_D, P_D, {"A": 2.0, "A'": 2.3, "A''": 3.0, "C": None}, PERIOD,
            note=NOTE), (12, 4.8), True),
        "figure_2": (lambda: plots.figure_2(traj, TIP, PERIOD, 0.7, PATH), (12, 4.8), False),
        "figure_3": (lambda: plots.figure_3(traj, TRANSITIONS), (8, 4.8), False),
        "figure_4": (lambda: plots.figure_4(traj, PERIOD), (9, 4.2), False),
        "figure_5": (lambda: plots.figure_5(TIP, T, 11.0, note=NOTE), (6.5, 5.5), True),
        "figure_6": (lambda: plots.figure_6(ROUNDS), (7, 4.2), False),
        "figure_7": (lambda: plots.figure_7(T, TIP, P_D), (12, 4.8), False),
        "figure_8": (lambda: plots.figure_8(T, V), (3 * 4.2, 4), False),
        "figure_coordinates": (lambda: plots.figure_coordinates(T, TIP, P_D, "round 1"),
                               (12, 4.2), False),
        "figure_torque": (lambda: plots.figure_torque(T, U, PERIOD, "U_1"), (9, 4.2), False),
        "figure_14": (lambda: plots.figure_14(T, y, y_star, P_D[:, 1], PERIOD), (9, 4.2),
                      False),
        "figure_path_and_y": (lambda: plots.figure_path_and(T, TIP, None, PERIOD, "path"),
                              (12, 4.8), False),
        "figure_path_and_u": (lambda: plots.figure_path_and(T, TIP, U, PERIOD, "path",
                                                             right_kind="u"), (12, 4.8), False),
        "figure_17": (lambda: plots.figure_17([("gamma2 = 1", T, y, y_star, TAUS),
                                                ("gamma2 = 3", T, y, y_star, TAUS)]),
                      (9, 4), False),
        "figure_18": (lambda: plots.figure_18([("a", T, U), ("b", T, 2 * U), ("c", T, -U)],
                                               PERIOD), (13.5, 4), False),
        "figure_19": (lambda: plots.figure_19(T, V, PERIOD, TRANSITIONS[0]), (12, 4.2), False),
        "figure_task": (lambda: plots.figure_task(traj, ["y", "0.7 - x"],
                                                   ["floor y >= 0", "wall x <= 0.7"], [0]),
                        (10, 8.5), False),
    }


CASES = _cases()


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, its CRC checked."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    length, kind = struct.unpack(">I4s", data[8:16])
    assert kind == b"IHDR" and length == 13
    body = data[16:29]
    (crc,) = struct.unpack(">I", data[29:33])
    assert zlib.crc32(kind + body) == crc
    width, height = struct.unpack(">II", body[:8])
    return width, height


def _check_png(path, figsize, note):
    data = path.read_bytes()
    width, height = _png_size(data)
    assert data[-12:] == b"\x00\x00\x00\x00IEND\xaeB`\x82"  # complete: ends with IEND
    nominal_w, nominal_h = figsize[0] * DPI, figsize[1] * DPI
    # tight bounding box: the blank margins are cut (more on the sides of the panels of
    # equal aspect: up to a quarter of the width), the note below the axes adds a line
    assert 0.75 * nominal_w <= width <= 1.02 * nominal_w, (width, nominal_w)
    assert 0.85 * nominal_h <= height <= (1.15 if note else 1.02) * nominal_h, (height, nominal_h)
    pixels = mpimg.imread(path)
    assert pixels.shape[:2] == (height, width)
    rgb = pixels[..., :3]
    gray = rgb.mean(axis=2)
    assert gray.var() > 1e-3  # not a blank image
    dark = np.mean(gray < 0.9)
    assert 0.01 < dark < 0.6, dark  # lines, text and shading, not a filled canvas
    return rgb


@pytest.mark.parametrize("name", sorted(CASES))
def test_figure_is_a_real_png(name, tmp_path):
    build, figsize, note = CASES[name]
    fig = build()
    assert isinstance(fig, Figure)
    assert tuple(fig.get_size_inches()) == pytest.approx(figsize)
    path = tmp_path / f"{name}.png"
    plots.save_figure(fig, path)
    assert fig.canvas.manager is None  # not held by pyplot: nothing to close
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left
    _check_png(path, figsize, note)


def test_the_paths_are_drawn_in_their_colours(tmp_path):
    """figure_2: the end-effector in tab:blue, q_d in tab:red, both visible."""
    path = tmp_path / "f2.png"
    plots.save_figure(plots.figure_2(_traj(), TIP, PERIOD, 0.7, PATH), path)
    rgb = _check_png(path, (12, 4.8), False)

    def share(colour):
        return np.mean(np.all(np.abs(rgb - np.array(colour) / 255) < 0.08, axis=2))

    assert share((31, 119, 180)) > 1e-3  # tab:blue
    assert share((214, 39, 40)) > 1e-4  # tab:red (alpha 0.8 over the blue in places)


def test_a_note_makes_the_figure_taller(tmp_path):
    a, b = tmp_path / "plain.png", tmp_path / "note.png"
    plots.save_figure(plots.figure_6(ROUNDS), a)
    plots.save_figure(plots.figure_6(ROUNDS, note=NOTE), b)
    (wa, ha), (wb, hb) = _png_size(a.read_bytes()), _png_size(b.read_bytes())
    assert hb > ha + 10 and wb >= wa


def test_a_note_is_kept_with_a_layout_of_the_rc_file_or_without_the_crop(tmp_path):
    """A note below the figure is saved whatever lays the figure out: a
    ``figure.autolayout`` of the user's ``matplotlibrc``, or ``crop=False`` (the task
    figure's save): a figure with text of its own is cut all the same."""
    import matplotlib

    from flexcontact.plots._common import add_note, subplots

    def red_share(path):
        rgb = mpimg.imread(path)[..., :3]
        return np.mean(np.all(np.abs(rgb - np.array((214, 39, 40)) / 255) < 0.1, axis=2))

    for autolayout, crop in ((True, True), (False, False), (True, False)):
        with matplotlib.rc_context({"figure.autolayout": autolayout}):
            fig, ax = subplots(figsize=(6, 3))
            ax.plot([0, 1], color="tab:blue")
            add_note(fig, "run FAILED at step 12 (a note in red)")
            path = tmp_path / f"note_{autolayout}_{crop}.png"
            plots.save_figure(fig, path, crop=crop)
        assert red_share(path) > 1e-4, (autolayout, crop)


def test_saved_figures_respect_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        plots.save_figure(plots.figure_6(ROUNDS), tmp_path / "f6.png")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "f6.png").st_mode) == 0o640


def test_circle_points_follow_the_controllers_circle():
    """plots.circle_points (NumPy, from the run context's summary) against the
    controller's own Circle (JAX) at 50 times over two turns."""
    circle = Circle(centre=(0.4, -0.1), radius=0.3, period=7.0, phase=0.25)
    path = {"type": "Circle", "centre": [0.4, -0.1], "radius": 0.3, "period": 7.0,
            "phase": 0.25}
    t = np.linspace(0.0, 14.0, 50)
    expected = np.stack([np.asarray(circle(tk)) for tk in t])
    np.testing.assert_allclose(plots.circle_points(path, t), expected, rtol=0, atol=1e-14)
    radius = np.hypot(*(plots.circle_points(path, t) - [0.4, -0.1]).T)
    np.testing.assert_allclose(radius, 0.3, atol=1e-14)


def test_the_circle_comes_from_the_run_context(tmp_path):
    """figure_2 with the tip path summary draws a dashed grey circle; without one (a task
    not given as a tip path) it draws none: fewer grey pixels. (The circle is moved off
    the drawn paths, which would cover it.)"""
    with_path, without = tmp_path / "with.png", tmp_path / "without.png"
    off = dict(PATH, centre=[0.45, 0.35], radius=0.2)
    plots.save_figure(plots.figure_2(_traj(), TIP, PERIOD, 0.7, off), with_path)
    plots.save_figure(plots.figure_2(_traj(), TIP, PERIOD, 0.7, None), without)

    def grey(path):  # tab:gray, (127, 127, 127)
        rgb = mpimg.imread(path)[..., :3]
        return np.mean(np.all(np.abs(rgb - 127 / 255) < 0.05, axis=2))

    assert grey(with_path) > grey(without) + 1e-4


def test_phase_spans_are_the_runs_of_equal_phase():
    """plots' phase_spans against the runs counted one point at a time, on a random
    sequence with runs of 1 to 5 points (single-point runs included), and on one point."""
    from flexcontact.plots._common import phase_spans

    rng = np.random.default_rng(3)
    phase = np.repeat(np.arange(40), rng.integers(1, 6, size=40))
    t = np.cumsum(rng.uniform(0.1, 1.0, size=phase.size))
    expected, start = [], 0
    for k in range(1, phase.size + 1):
        if k == phase.size or phase[k] != phase[start]:
            expected.append((t[start], t[k - 1], start))
            start = k
    assert phase_spans(t, phase) == expected
    assert phase_spans(t[:1], phase[:1]) == [(t[0], t[0], 0)]
    assert phase_spans(t[:0], phase[:0]) == []
