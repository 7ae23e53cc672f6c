"""The simulated DAVIS240C-like pixel (simulate/esim.py) and lens (simulate/render.py), each effect
on a constructed scene with a known answer: asymmetric thresholds on a ramp, the refractory floor,
per-event threshold noise, leak, shot noise, hot pixels, the photoreceptor low-pass, and the lens
distortion against cv2.projectPoints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from eventpose.simulate.esim import (
    EventSimulatorConfig,
    sample_contrast_thresholds,
    simulate_events,
)
from eventpose.simulate.render import SceneRenderer, distortion_maps
from eventpose.simulate.scene import build_scene
from eventpose.simulate.sequence import DAVIS240C_CALIBRATION, default_calibration
from eventpose.simulate.trajectory import HOME_POSITION, HOME_ROTATION
from eventpose.types import Calibration

W, H = 24, 18


def _flat(value: float, shape=(H, W)) -> np.ndarray:
    return np.full(shape, value, np.float32)


def _pixel(ev) -> np.ndarray:
    return ev.y.astype(np.int64) * W + ev.x


def _intervals(ev) -> np.ndarray:
    pixel = _pixel(ev)
    order = np.lexsort((ev.t, pixel))
    same = pixel[order][1:] == pixel[order][:-1]
    return np.diff(ev.t[order])[same]


# ------------------------------------------------------------------------------- thresholds
def test_on_ramp_under_asymmetric_thresholds_gives_the_expected_counts():
    """Log intensity rises by A(col) = 0.35 + 0.3 col, then falls by 2.2 below its start: with
    C+ = 0.3 and C- = 0.1 (no spread) a pixel makes floor(A / 0.3) ON events and then, from its
    last level 0.3 floor(A / 0.3) down to 0.3 floor(A / 0.3) - A - 2.2 ... - 0.05 below its start,
    floor((0.3 floor(A / 0.3) + 0.05) / 0.1) OFF events."""
    config = EventSimulatorConfig.ideal(contrast_threshold_pos=0.3, contrast_threshold_neg=0.1,
                                        contrast_threshold_sigma_pos=0.0, contrast_threshold_sigma_neg=0.0)
    amplitude = np.tile((0.35 + 0.3 * (np.arange(W) % 5)).astype(np.float32), (H, 1))

    def render_log(t: float) -> np.ndarray:
        rise = min(t / 0.5, 1.0)
        fall = min(max(t - 0.5, 0.0) / 0.5, 1.0)
        return (amplitude * rise - (amplitude + 0.05) * fall).astype(np.float32)

    rng = np.random.default_rng(0)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    assert np.all(c_pos == np.float32(0.3)) and np.all(c_neg == np.float32(0.1))
    ev = simulate_events(render_log, 0.0, 1.0, c_pos, c_neg, config, rng)
    on = ev.p > 0
    assert np.all(ev.t[on] <= 0.5 + 1e-6) and np.all(ev.t[~on] > 0.5)  # ON only on the rise
    n_on = np.floor(amplitude / 0.3 + 1e-6).astype(int)  # 1 .. 5
    n_off = np.floor((0.3 * n_on + 0.05) / 0.1 + 1e-6).astype(int)
    assert n_on.min() == 1 and n_on.max() == 5
    np.testing.assert_array_equal(np.bincount(_pixel(ev)[on], minlength=H * W).reshape(H, W), n_on)
    np.testing.assert_array_equal(np.bincount(_pixel(ev)[~on], minlength=H * W).reshape(H, W), n_off)


def test_per_event_threshold_noise_spreads_the_inter_event_level():
    """On a linear ramp of slope 10 / s the level between two events of a pixel is 10 x their
    interval: exactly the threshold without per-event noise, N(C+, sigma) with it."""
    slope = 10.0

    def render_log(t: float) -> np.ndarray:
        return _flat(slope * t)

    levels = {}
    for sigma in (0.0, 0.05):
        config = EventSimulatorConfig.ideal(contrast_threshold_pos=0.3, contrast_threshold_sigma_pos=0.0,
                                            threshold_noise_sigma=sigma)
        rng = np.random.default_rng(1)
        c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
        ev = simulate_events(render_log, 0.0, 3.0, c_pos, c_neg, config, rng)
        assert np.all(ev.p > 0)
        levels[sigma] = slope * _intervals(ev)
    assert levels[0.0].size > 3000 and np.abs(levels[0.0] - 0.3).max() < 2e-4  # 1 us ticks
    noisy = levels[0.05]
    assert noisy.size > 3000
    assert abs(noisy.mean() - 0.3) < 0.005
    assert 0.045 < noisy.std() < 0.055


# ------------------------------------------------------------------------------- refractory
def test_refractory_period_floors_the_same_pixel_interval():
    """A fast grating with every DAVIS effect on (noise, hot pixels, leak): no two events of a
    pixel closer than the refractory period, and the floor is reached."""
    config = EventSimulatorConfig(refractory_s=2e-3, hot_pixel_count=5, hot_pixel_rate_hz=2000.0)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)

    def render_log(t: float) -> np.ndarray:
        return (1.5 * np.sin(0.5 * x + 0.3 * y - 300.0 * t)).astype(np.float32)

    rng = np.random.default_rng(2)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(render_log, 0.0, 0.3, c_pos, c_neg, config, rng)
    gaps = _intervals(ev)
    assert gaps.size > 5000
    assert gaps.min() >= 2e-3 - 1e-9
    assert np.mean(gaps < 2.1e-3) > 0.05  # the hot pixels and the grating press against it


# ----------------------------------------------------------------------- leak, noise, hot pixels
def test_leak_rate_on_a_static_scene():
    """Leak at 5 Hz: the reference falls by 5 C+ per second, so a static pixel with a fixed
    threshold fires ON at 0.2, 0.4, ... s: 10 events in 2.05 s; with per-event threshold noise
    the rate is still about 5 Hz."""
    config = EventSimulatorConfig.ideal(leak_rate_hz=5.0)
    rng = np.random.default_rng(3)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(lambda t: _flat(-1.0), 0.0, 2.05, c_pos, c_neg, config, rng)
    assert np.all(ev.p > 0)
    np.testing.assert_array_equal(np.bincount(_pixel(ev), minlength=H * W), 10)
    first = ev.t[np.unique(_pixel(ev), return_index=True)[1]]
    np.testing.assert_allclose(first, 0.2, atol=2e-5)  # interpolated within the 1 ms steps
    noisy = EventSimulatorConfig.ideal(leak_rate_hz=5.0, threshold_noise_sigma=0.05)
    ev = simulate_events(lambda t: _flat(-1.0), 0.0, 4.0, c_pos, c_neg, noisy, rng)
    assert abs(len(ev) / (H * W * 4.0) - 5.0) < 0.25


def test_hot_pixels_fire_at_their_rate():
    config = EventSimulatorConfig.ideal(hot_pixel_count=4, hot_pixel_rate_hz=300.0, hot_pixel_on_fraction=1.0)
    rng = np.random.default_rng(4)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(lambda t: _flat(0.0), 0.0, 2.0, c_pos, c_neg, config, rng)
    counts = np.bincount(_pixel(ev), minlength=H * W)
    assert np.count_nonzero(counts) == 4 and np.all(ev.p > 0)
    expected = 300.0 * 2.0
    assert np.all(np.abs(counts[counts > 0] - expected) < 5 * np.sqrt(expected))


def test_shot_noise_is_more_frequent_in_the_dark_and_keeps_its_polarity_balance():
    """Left half dark (intensity 0), right half bright (intensity 1): with dark gain 3 the dark
    pixels fire at 4 x the bright pixels' 10 Hz; 80 % ON."""
    config = EventSimulatorConfig.ideal(shot_noise_rate_hz=10.0, shot_noise_dark_gain=3.0, shot_noise_on_fraction=0.8)
    image = _flat(0.0)
    image[:, : W // 2] = np.log(config.log_eps)

    rng = np.random.default_rng(5)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(lambda t: image, 0.0, 5.0, c_pos, c_neg, config, rng)
    dark = ev.x < W // 2
    half = H * W // 2 * 5.0
    assert abs(np.count_nonzero(~dark) - 10.0 * half) < 5 * np.sqrt(10.0 * half)
    assert abs(np.count_nonzero(dark) - 40.0 * half) < 5 * np.sqrt(40.0 * half)
    assert abs(np.mean(ev.p > 0) - 0.8) < 0.02


# --------------------------------------------------------------------------------- low-pass
def test_lowpass_delays_a_step_more_in_a_dark_pixel():
    """A log step of ln 2 (intensity doubling) at t = 0: the filter's output is
    ln 2 (1 - exp(-t / tau)) with tau = 1 / (2 pi f), f = 300 Hz x (0.1 + 0.9 I) at the new
    intensity I; so the k-th ON event (C+ = 0.1) comes at -tau ln(1 - 0.1 k / ln 2), about 8.5 x
    later in a pixel going 0.01 -> 0.02 than in one going 0.5 -> 1.0."""
    config = EventSimulatorConfig.ideal(contrast_threshold_pos=0.1, contrast_threshold_neg=0.1,
                                        contrast_threshold_sigma_pos=0.0, contrast_threshold_sigma_neg=0.0,
                                        lowpass_cutoff_hz=300.0, lowpass_dark_fraction=0.1, log_eps=1e-6)
    before, after = _flat(0.5), _flat(1.0)
    before[:, : W // 2], after[:, : W // 2] = 0.01, 0.02
    log_before, log_after = np.log(before + 1e-6), np.log(after + 1e-6)
    rng = np.random.default_rng(6)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    ev = simulate_events(lambda t: log_before if t <= 0 else log_after, 0.0, 0.1, c_pos, c_neg, config, rng)
    assert np.all(ev.p > 0)
    step = float(np.log(2.0))
    k = np.arange(1, int(step / 0.1) + 1)
    for dark, intensity in ((True, 0.02), (False, 1.0)):
        sel = (ev.x < W // 2) == dark
        pixel = _pixel(ev)[sel]
        assert np.all(np.bincount(pixel, minlength=H * W)[pixel] == k.size)
        t = np.sort(ev.t[sel][pixel == pixel[0]])
        tau = 1.0 / (2 * np.pi * 300.0 * (0.1 + 0.9 * intensity))
        expected = -tau * np.log(1.0 - 0.1 * k / step)
        np.testing.assert_allclose(t, expected, rtol=0.05, atol=3e-5)
    # and it attenuates: a 1 ms pulse of the same height reaches the bright pixels' thresholds
    # many times, the dark ones' hardly
    ev = simulate_events(lambda t: log_after if 0 < t <= 1e-3 else log_before, 0.0, 0.05, c_pos, c_neg, config,
                         rng)
    on = ev.p > 0
    bright_on = np.count_nonzero(on & (ev.x >= W // 2)) / (H * W // 2)
    dark_on = np.count_nonzero(on & (ev.x < W // 2)) / (H * W // 2)
    assert bright_on >= 5 and dark_on <= 2


def test_step_limit_still_bounds_the_lowpassed_change_per_sample():
    """With the low-pass on, the samples are fine enough that neither the rendered nor the
    low-passed log intensity (the documented IIR recomputed here) changes by much more than the
    smaller threshold x max_step_fraction between two of them."""
    config = EventSimulatorConfig(hot_pixel_count=0, shot_noise_rate_hz=0.0)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    times = []

    def image(t: float) -> np.ndarray:
        return (2.0 * np.sin(0.4 * x - 200.0 * t * (1 + 5 * t)) - 2.5).astype(np.float32)

    def render_log(t: float) -> np.ndarray:
        times.append(t)
        return image(t)

    rng = np.random.default_rng(7)
    c_pos, c_neg = sample_contrast_thresholds((H, W), config, rng)
    simulate_events(render_log, 0.0, 0.2, c_pos, c_neg, config, rng)
    times = np.array(times)
    raw = np.stack([image(t) for t in times]).astype(np.float64)
    filtered = [raw[0]]
    for k in range(1, len(times)):
        intensity = np.exp(raw[k]) - config.log_eps
        cutoff = config.lowpass_cutoff_hz * (config.lowpass_dark_fraction + (1 - config.lowpass_dark_fraction) * intensity)
        a = 1.0 - np.exp(-2 * np.pi * cutoff * (times[k] - times[k - 1]))
        filtered.append(filtered[-1] + a * (raw[k] - filtered[-1]))
    filtered = np.stack(filtered)
    limit = config.max_step_fraction * min(config.contrast_threshold_pos, config.contrast_threshold_neg)
    for signal in (raw, filtered):
        jumps = np.abs(np.diff(signal, axis=0)).max(axis=(1, 2))
        assert np.mean(jumps <= limit * 1.2) > 0.95
    assert np.abs(filtered - raw).max() > 0.5  # the filter lags visibly at these speeds


# ---------------------------------------------------------------------------------- the lens
def test_distortion_maps_invert_cv2_project_points():
    """Each raw pixel's canvas position, taken back to a ray, projects (cv2.projectPoints with the
    dataset's coefficients) onto that raw pixel; the barrel lens pulls the corners inwards."""
    cal = DAVIS240C_CALIBRATION
    canvas_k, (cw, ch), maps = distortion_maps(cal, 240, 180)
    assert cw > 240 and ch > 180
    map_x, map_y = maps
    raw = np.array([[0, 0], [239, 0], [0, 179], [239, 179], [120, 90], [30, 150], [200, 40]], np.float64)
    canvas = np.stack([map_x[raw[:, 1].astype(int), raw[:, 0].astype(int)],
                       map_y[raw[:, 1].astype(int), raw[:, 0].astype(int)]], axis=1).astype(np.float64)
    rays = np.concatenate([(canvas - canvas_k[:2, 2]) / [cal.fx, cal.fy], np.ones((len(raw), 1))], axis=1)
    back = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cal.camera_matrix(), np.array(cal.distortion))[0]
    np.testing.assert_allclose(back.reshape(-1, 2), raw, atol=1e-3)
    # the corner (0, 0) sees a ray far outside the pinhole's view of that pixel
    pinhole_corner = -canvas_k[:2, 2]  # the raw corner's canvas position minus the principal point
    assert np.all(canvas[0] - canvas_k[:2, 2] < pinhole_corner + [cal.cx, cal.cy] - 20)
    assert distortion_maps(Calibration(200, 200, 120, 90), 240, 180)[2] is None


def test_distorted_render_is_the_pinhole_render_moved_by_the_lens():
    """A raw pixel of the distorted render shows what the pinhole camera shows at the pixel
    cv2.undistortPoints gives for it (where that lies inside the pinhole image)."""
    scene = build_scene("poster", np.random.default_rng(8))
    cal = default_calibration()
    pinhole = Calibration(cal.fx, cal.fy, cal.cx, cal.cy)
    distorted = SceneRenderer(scene, cal, 240, 180).render(HOME_ROTATION, HOME_POSITION, 0.0)
    ideal = SceneRenderer(scene, pinhole, 240, 180).render(HOME_ROTATION, HOME_POSITION, 0.0)
    ys, xs = np.mgrid[10:170:7, 10:230:7]
    raw = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    undist = cv2.undistortPoints(raw.reshape(-1, 1, 2), cal.camera_matrix(), np.array(cal.distortion),
                                 P=cal.camera_matrix()).reshape(-1, 2)
    inside = (undist[:, 0] > 2) & (undist[:, 0] < 237) & (undist[:, 1] > 2) & (undist[:, 1] < 177)
    moved = np.linalg.norm(undist - raw, axis=1) > 3
    assert np.count_nonzero(inside & moved) > 50
    sampled = cv2.remap(ideal, undist[:, 0].astype(np.float32).reshape(1, -1),
                        undist[:, 1].astype(np.float32).reshape(1, -1), cv2.INTER_LINEAR).ravel()
    at_raw = distorted[raw[:, 1].astype(int), raw[:, 0].astype(int)]
    same_pixel = ideal[raw[:, 1].astype(int), raw[:, 0].astype(int)]
    sel = inside & moved
    err = np.abs(at_raw - sampled)[sel].mean()
    assert err < 0.2 * np.abs(at_raw - same_pixel)[sel].mean()
    assert err < 0.01


@pytest.mark.parametrize("size", [(240, 180), (48, 36)])
def test_default_calibration_is_the_dataset_davis240c_scaled(size):
    width, height = size
    cal = default_calibration(width, height)
    s = width / 240
    assert cal.distortion == DAVIS240C_CALIBRATION.distortion and cal.distortion[0] == pytest.approx(-0.368436311798)
    np.testing.assert_allclose([cal.fx, cal.fy, cal.cx, cal.cy],
                               [199.092366542 * s, 198.82882047 * s, 132.192071378 * s, 110.712660011 * height / 180])
