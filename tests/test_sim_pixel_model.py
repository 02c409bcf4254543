"""The pixel model against its physics: the lens's blur, the photoreceptor's low-pass, leak, jitter, the starting
levels; and the sector-disk twin of the real roll recording against a disk of known geometry."""

import math

import numpy as np
import pytest

from faithpilot.sim.pixel_model import PixelArray, blur_log_frame
from faithpilot.sim.settings import EventSimSettings

W, H = 40, 30


def settings(**kw) -> EventSimSettings:
    """The clean, noise-free pixel with exactly the effects kw turns on."""
    base = dict(contrast_threshold=0.2, contrast_threshold_std=0.0, refractory_us=0, noise_rate_hz=0.0)
    return EventSimSettings(**(EventSimSettings().clean_pixels().model_dump() | base | kw))


def flat(value: float) -> np.ndarray:
    return np.full(W * H, value)


def test_blur_of_a_step_is_the_gaussian_cdf_in_linear_irradiance():
    x = np.repeat(np.arange(W), H)
    log_frame = np.where(x < 20, math.log(0.2), math.log(0.8))
    out = np.empty_like(log_frame)
    blur_log_frame(log_frame, W, H, 1.5, out)
    row = np.exp(out.reshape(W, H)[:, 15])
    # sampled Gaussian kernel: each pixel the sum of weights of the bright pixels (x >= 20)
    k = np.exp(-0.5 * (np.arange(-5, 6) / 1.5) ** 2)
    k /= k.sum()
    for px in range(14, 26):
        bright = sum(w for off, w in zip(range(-5, 6), k) if px + off >= 20)
        assert row[px] == pytest.approx(0.2 + 0.6 * bright, rel=1e-9)
    assert row[0] == pytest.approx(0.2) and row[-1] == pytest.approx(0.8)


def _per_pixel_blur(log_frame, width, height, sigma_px):
    """The blur as one loop per output pixel: each sum from 0.0 in kernel order, borders clamped."""
    r = max(1, math.ceil(3.0 * sigma_px))
    k = [math.exp(-0.5 * (i / sigma_px) ** 2) for i in range(-r, r + 1)]
    total = 0.0
    for w in k:
        total += w
    k = [w / total for w in k]
    linear = [math.exp(v) for v in log_frame]
    along_y = [0.0] * (width * height)
    for x in range(width):
        for y in range(height):
            acc = 0.0
            for j in range(-r, r + 1):
                acc += k[j + r] * linear[x * height + min(max(y + j, 0), height - 1)]
            along_y[x * height + y] = acc
    out = np.empty(width * height)
    for x in range(width):
        for y in range(height):
            acc = 0.0
            for j in range(-r, r + 1):
                acc += k[j + r] * along_y[min(max(x + j, 0), width - 1) * height + y]
            out[x * height + y] = math.log(acc)
    return out


@pytest.mark.parametrize("width, height, sigma_px", [(W, H, 1.3), (W, H, 5.0), (7, 5, 1.3), (12, 9, 2.0)])
def test_blur_is_the_per_pixel_sum_to_the_bit(width, height, sigma_px):
    # flat patches (a repeated value reuses its exp and log), noise, and frames narrower than the kernel
    rng = np.random.default_rng(3)
    log_frame = np.where(rng.random(width * height) < 0.5, math.log(0.3), rng.normal(-1.0, 0.5, width * height))
    out = np.empty_like(log_frame)
    blur_log_frame(log_frame, width, height, sigma_px, out)
    assert out.tobytes() == _per_pixel_blur(log_frame, width, height, sigma_px).tobytes()


def test_photoreceptor_is_the_per_pixel_formula_to_the_bit():
    rng = np.random.default_rng(4)
    target = np.where(rng.random(W * H) < 0.5, math.log(0.3), rng.normal(-1.0, 1.0, W * H))
    target[:10] = 0.5  # brighter than 1: the cutoff is capped
    target[10:20] = -6.0  # below the floor
    pixels = PixelArray(W, H, settings(photoreceptor_cutoff_hz=300.0), np.random.default_rng(0))
    pixels.reset(0, flat(-1.0))
    pixels.step(700, target)
    f = [300.0 * min(max(math.exp(v), 0.01), 1.0) for v in target]
    expected = [v + (-1.0 - v) * math.exp(-2.0 * math.pi * fi * 700e-6) for v, fi in zip(target, f)]
    assert pixels._level.tobytes() == np.array(expected).tobytes()


def test_photoreceptor_follows_a_step_with_its_intensity_scaled_cutoff():
    cutoff_hz = 100.0
    for irradiance in (1.0, 0.25):
        pixels = PixelArray(W, H, settings(photoreceptor_cutoff_hz=cutoff_hz), np.random.default_rng(0))
        pixels.reset(0, flat(math.log(irradiance) - 1.0))
        pixels.step(1_000, flat(math.log(irradiance)))
        tau_s = 1.0 / (2 * math.pi * cutoff_hz * irradiance)
        expected = math.log(irradiance) - math.exp(-1e-3 / tau_s)
        assert pixels._level[0] == pytest.approx(expected, rel=1e-9)


def test_low_pass_delays_the_events_of_a_step():
    sharp = PixelArray(W, H, settings(), np.random.default_rng(0))
    slow = PixelArray(W, H, settings(photoreceptor_cutoff_hz=50.0), np.random.default_rng(0))
    t_mean = {}
    for name, pixels in (("sharp", sharp), ("slow", slow)):
        pixels.reset(0, flat(math.log(0.5)))
        events = np.concatenate([pixels.step(t, flat(math.log(1.0))) for t in range(1_000, 40_001, 1_000)])
        assert np.all(events["p"] == 1)
        t_mean[name] = events["t_us"].mean()
    # log 2 = 3.47 C: 3 ON events per pixel either way, the low-passed ones later (tau 3.2 ms at irradiance 1)
    assert t_mean["sharp"] < 1_000 < 3_000 < t_mean["slow"]


def test_leak_fires_on_events_at_its_rate_in_a_still_scene():
    pixels = PixelArray(W, H, settings(leak_rate_hz=2.0), np.random.default_rng(0))
    pixels.reset(0, flat(-1.0))
    events = np.concatenate([pixels.step(t, flat(-1.0)) for t in range(10_000, 2_000_001, 10_000)])
    assert np.all(events["p"] == 1)
    assert events.size / (W * H) == pytest.approx(4.0, abs=0.01)  # 2 s at 2 Hz


def test_no_leak_no_noise_a_still_scene_is_silent_whatever_the_starting_levels():
    pixels = PixelArray(W, H, settings(initial_level_spread=3.0), np.random.default_rng(0))
    pixels.reset(0, flat(-1.0))
    assert sum(pixels.step(t, flat(-1.0)).size for t in range(10_000, 200_001, 10_000)) == 0


def test_starting_spread_staggers_the_first_events_of_an_edge():
    """A step of 1.1 C: settled pixels all fire exactly one event. With a starting spread of 0.5 C (a Gaussian
    offset d of the memorised level), a pixel fires floor(1.1 - d / C): none when d > 0.1 C, two when d < -0.9 C."""
    counts = {}
    for spread in (0.0, 0.5):
        pixels = PixelArray(W, H, settings(initial_level_spread=spread), np.random.default_rng(1))
        pixels.reset(0, flat(-1.0))
        events = pixels.step(1_000, flat(-1.0 + 0.22))
        counts[spread] = np.bincount(events["x"].astype(int) * H + events["y"], minlength=W * H)
    assert np.all(counts[0.0] == 1)
    normal_cdf = (lambda z: 0.5 * (1.0 + math.erf(z / math.sqrt(2.0))))
    n = W * H
    for events_fired, probability in ((0, 1.0 - normal_cdf(0.1 / 0.5)), (2, normal_cdf(-0.9 / 0.5))):
        measured = (counts[0.5] == events_fired).mean()
        assert measured == pytest.approx(probability, abs=4 * math.sqrt(probability * (1 - probability) / n))


def test_timestamp_jitter_has_its_std_and_keeps_the_order():
    events = {}
    for jitter in (0.0, 200.0):
        pixels = PixelArray(W, H, settings(timestamp_jitter_us=jitter), np.random.default_rng(2))
        pixels.reset(0, flat(-2.0))
        events[jitter] = pixels.step(100_000, flat(-2.0 + 0.2 * 5.5))  # 5 events a pixel, 18.2 ms apart
    assert np.all(np.diff(events[200.0]["t_us"]) >= 0)
    clean = np.sort(events[0.0]["t_us"])
    assert events[0.0].size == events[200.0].size == 5 * W * H
    # the same crossings, each moved by its jitter: the sorted times differ by about the std
    assert np.std(np.sort(events[200.0]["t_us"]) - clean) < 400
    per_pixel = {}
    for jitter, ev in events.items():
        order = np.lexsort((ev["t_us"], ev["x"].astype(int) * H + ev["y"]))
        per_pixel[jitter] = ev["t_us"][order].astype(np.int64)
    assert np.std(per_pixel[200.0] - per_pixel[0.0]) == pytest.approx(200.0, rel=0.05)


def test_clean_pixels_turn_the_sensor_effects_off():
    real = EventSimSettings(blur_sigma_px=1.3, photoreceptor_cutoff_hz=300.0, leak_rate_hz=0.1,
                            timestamp_jitter_us=100.0, initial_level_spread=0.4, noise_rate_hz=0.3)
    clean = real.clean_pixels()
    assert (clean.blur_sigma_px, clean.photoreceptor_cutoff_hz, clean.leak_rate_hz, clean.timestamp_jitter_us,
            clean.initial_level_spread) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert clean.noise_rate_hz == real.noise_rate_hz and clean.contrast_threshold == real.contrast_threshold


def test_the_sector_disk_fit_recovers_a_known_disk():
    """A disk of known centre, rays and contrasts, rolled at 30 deg/s about a known centre and simulated with
    clean pixels: the fit finds its centre within 1 px, its rays within 1.5 deg, each ray's events per passage
    within 0.6 of its contrast over C."""
    from faithpilot.bench import sim_vs_real as svr
    from faithpilot.config import FaithpilotConfig

    config = FaithpilotConfig()
    c = config.camera
    truth = svr.SectorDisk((c.cx_px - 6.0, c.cy_px + 8.0), np.array([20.0, 70.0, 115.0, 160.0, 200.0, 250.0,
                                                                       295.0, 340.0]),
                           np.array([1, 1, -1, -1, 1, 1, -1, -1]), np.array([2.0, 4.0, 4.0, 2.0, 2.0, 4.0, 4.0, 2.0]))
    t_us = np.arange(0, 700_001, 500)
    imu = np.zeros(t_us.size, dtype=[("t_us", "<i8")] + [(f"g{a}_radps", "<f8") for a in "xyz"])
    imu["t_us"] = t_us
    # camera_from_imu maps the IMU's +z to the optical +z: a roll of -30 deg/s turns the disk's angles down
    imu["gz_radps"] = -math.radians(30.0) * config.pipeline.derotation.camera_from_imu.count("+z")
    events = svr.simulate_roll(truth, imu, config, settings(), seed=0, t_end_us=int(t_us[-1]))
    fitted = svr.fit_sector_disk(events, imu, config)
    assert np.hypot(fitted.centre_px[0] - truth.centre_px[0], fitted.centre_px[1] - truth.centre_px[1]) <= 1.0
    assert np.abs(fitted.ray_deg - truth.ray_deg).max() <= 1.5
    assert np.array_equal(fitted.polarity, truth.polarity)
    assert np.abs(fitted.events_per_passage - truth.events_per_passage).max() <= 0.6
