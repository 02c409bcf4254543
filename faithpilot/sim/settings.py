"""Tunables of the simulator and of the closed-loop bench flight: sim.toml, beside the flight's config.toml.

sim.toml is read only by the simulator and the benchmarks (`faithpilot sim --sim-config`); the flight process never
sees it. A simulated flight needs both files: `SimConfig` is the flight configuration plus these settings as `.sim`.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from faithpilot.config import FaithpilotConfig, load_config, parse_model, read_toml
from faithpilot.settings_base import Section


class EventSimSettings(Section):
    """The event-camera simulator (faithpilot.sim.event_sim), ESIM / v2e style."""

    #: Mean contrast threshold C of log-intensity crossings (ESIM / v2e), and its per-pixel std (Gaussian mismatch,
    #: drawn separately for ON and OFF).
    contrast_threshold: float = Field(0.2, gt=0.0, le=2.0)
    contrast_threshold_std: float = Field(0.02, ge=0.0, le=1.0)
    #: Pixel refractory period of the simulated sensor, µs.
    refractory_us: int = Field(100, ge=0, le=100_000)
    #: Background-activity noise per pixel (Poisson), Hz. 0.25: the real DAVIS240C roll recording's background
    #: activity (`faithpilot bench sim-vs-real`).
    noise_rate_hz: float = Field(0.25, ge=0.0, le=100.0)
    #: Hot pixels: how many fire on their own, and their Poisson rate, Hz.
    hot_pixel_count: int = Field(0, ge=0, le=10_000)
    hot_pixel_rate_hz: float = Field(50.0, ge=0.0, le=10_000.0)
    #: The lens's blur: std of a Gaussian point-spread function on the sensor, px (0 = a sharp image). 1.3: fitted
    #: on the real roll recording's intervals within a pixel's burst (0.6 / 1.0 / 1.8 crossing times, bench sim-vs-real).
    blur_sigma_px: float = Field(1.3, ge=0.0, le=5.0)
    #: Photoreceptor low-pass cutoff at a linear irradiance of 1, Hz, scaled down with the irradiance (v2e's
    #: intensity-dependent bandwidth; 0 = no low-pass). Not identifiable on the real recording (its fastest crossing
    #: takes 10 ms): a v2e-style value.
    photoreceptor_cutoff_hz: float = Field(300.0, ge=0.0, le=10_000.0)
    #: Leak events: a still pixel's memorised level drifts by this many ON thresholds per second, Hz (v2e's 0.1).
    leak_rate_hz: float = Field(0.1, ge=0.0, le=10.0)
    #: Std of the Gaussian jitter on every event's timestamp, µs (not identifiable on the real recording).
    timestamp_jitter_us: float = Field(100.0, ge=0.0, le=10_000.0)
    #: Std of each pixel's memorised level at the start about the first frame's, in thresholds C (Gaussian, kept
    #: between the pixel's two thresholds). 0 = every pixel settled exactly on the frame, so neighbours fire an
    #: edge's events in step; a running sensor's pixels differ by their histories (threshold mismatch). 0.45: fitted
    #: on the real roll recording's flow yield under the flight's plane fit (3 outlier refits: 14.8 % of events,
    #: simulated 14.7 %; 0.38 had fitted it with 1 refit, 8.5 %; a spread of 0 gives 24 % there, a uniform one 2 %).
    initial_level_spread: float = Field(0.45, ge=0.0, le=10.0)
    #: Largest log-intensity change allowed between two renders before the step is refined (99.9th percentile
    #: over the pixels). 1.0 = 5 C keeps an anti-aliased hard edge of log contrast 2 under ~1/2 px of motion per
    #: render; 0.5 halves the timestamp error and doubles the renders (`python -m faithpilot.sim.event_sim --bench`);
    #: 0.1 pins every step at min_render_dt_us on a hard texture edge (about 5000 renders per simulated second).
    max_log_step: float = Field(1.0, gt=0.0, le=2.0)
    min_render_dt_us: int = Field(200, ge=10, le=100_000)
    max_render_dt_us: int = Field(5_000, ge=100, le=100_000)
    #: Anti-aliasing: rays per pixel along each axis (2 -> 4 rays per pixel, intensities averaged).
    supersample: int = Field(2, ge=1, le=8)
    #: Renderer threads (numba prange); 0 = every core. 1 keeps a simulator to one core, e.g. under --jobs.
    render_threads: int = Field(1, ge=0, le=256)

    def clean_pixels(self) -> "EventSimSettings":
        """These settings with the ideal pixel: a sharp image, no photoreceptor low-pass, no leak, exact
        timestamps (the analytic tests' pixel; threshold mismatch, refractory period and noise stay as set)."""
        return self.model_copy(update={"blur_sigma_px": 0.0, "photoreceptor_cutoff_hz": 0.0, "leak_rate_hz": 0.0,
                                       "timestamp_jitter_us": 0.0, "initial_level_spread": 0.0})

    @model_validator(mode="after")
    def _render_dt_order(self) -> "EventSimSettings":
        if self.min_render_dt_us > self.max_render_dt_us:
            raise ValueError(
                f"min_render_dt_us ({self.min_render_dt_us}) must not exceed max_render_dt_us ({self.max_render_dt_us})"
            )
        return self


class ImuSimSettings(Section):
    """The camera IMU simulator (faithpilot.sim.imu_sim): samples in the libcaer IMU frame."""

    rate_hz: float = Field(1000.0, ge=50.0, le=8000.0)
    #: White noise std per sample, and the std of the constant per-axis bias drawn once per run.
    gyro_noise_radps: float = Field(0.005, ge=0.0, le=1.0)
    gyro_bias_radps: float = Field(0.002, ge=0.0, le=1.0)
    accel_noise_mps2: float = Field(0.05, ge=0.0, le=10.0)
    accel_bias_mps2: float = Field(0.05, ge=0.0, le=10.0)
    #: Reported die temperature, °C.
    temp_c: float = Field(35.0, ge=-40.0, le=125.0)


class VehicleSettings(Section):
    """The simulated quadrotor (faithpilot.sim.vehicle): iNav ANGLE-mode response and rigid-body translation."""

    #: Integration rate, Hz (>= 200 so the attitude lag is resolved).
    rate_hz: float = Field(400.0, ge=200.0, le=5000.0)
    #: First-order time constant of the attitude response to a stick target, s.
    attitude_time_constant_s: float = Field(0.1, gt=0.0, le=5.0)
    #: First-order time constant of thrust to a throttle change (motor/ESC lag), s.
    thrust_time_constant_s: float = Field(0.03, gt=0.0, le=2.0)
    #: Throttle pulse giving zero thrust, µs.
    idle_throttle_us: int = Field(1000, ge=800, le=1500)
    #: Throttle pulse whose thrust equals the weight, µs (should match control.altitude.hover_throttle_us).
    hover_throttle_us: int = Field(1450, ge=1000, le=2000)
    #: Thrust at full throttle is capped at this many g.
    max_thrust_g: float = Field(2.5, ge=1.0, le=10.0)
    #: Linear drag coefficient: drag acceleration = -drag_per_s * velocity, 1/s. The closed loop overrides it per
    #: flight so that control.cruise_pitch_deg settles at the scenario's cruise speed (drag = g·tan(pitch) / speed);
    #: only direct users of Vehicle see this value.
    drag_per_s: float = Field(0.5, ge=0.0, le=10.0)
    #: Yaw rate at full yaw stick, deg/s.
    max_yaw_rate_dps: float = Field(180.0, gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _check(self):
        if self.idle_throttle_us >= self.hover_throttle_us:
            raise ValueError(
                f"idle_throttle_us = {self.idle_throttle_us} must be below hover_throttle_us = {self.hover_throttle_us}"
            )
        return self


class SceneFamilySettings(Section):
    """The scene family of `faithpilot sim --family` campaigns (faithpilot.sim.family): each trial draws its own
    arena, pole(s), lighting and flight uniformly from these ranges; the collision fraction, start distance, near-pass
    clearance and noise come from the scenario's ranges."""

    #: Diameter of each pole, m.
    pole_diameter_range_m: tuple[float, float] = (0.2, 1.0)
    #: Side of the square arena, m (longer along the course when the obstacles need it).
    arena_size_range_m: tuple[float, float] = (8.0, 16.0)
    #: Factor on the event contrast threshold (the lighting: dim light lowers the contrast the sensor sees).
    contrast_scale_range: tuple[float, float] = (0.7, 1.4)
    speed_range_mps: tuple[float, float] = (0.5, 2.5)
    heading_range_deg: tuple[float, float] = (-30.0, 30.0)
    #: Brightness of the dark and of the light side of a trial's contrast polarity (dark-on-light: a dark pole
    #: before light walls; light-on-dark: the other way round).
    dark_brightness_range: tuple[float, float] = (0.06, 0.2)
    light_brightness_range: tuple[float, float] = (0.45, 0.85)
    #: Texture period (stripe width, checker square, noise cell) of the poles, and of the walls and floor, m.
    pole_period_range_m: tuple[float, float] = (0.03, 0.3)
    background_period_range_m: tuple[float, float] = (0.1, 1.0)
    #: Log-intensity contrast of the poles' textures, and of the background's.
    pole_contrast_range: tuple[float, float] = (0.3, 1.0)
    background_contrast_range: tuple[float, float] = (0.2, 0.6)
    #: Density of a textured family's pole texture, and of a low-texture family's (whose poles are plain in
    #: low_texture_plain_fraction of the trials).
    textured_density_range: tuple[float, float] = (0.3, 1.0)
    low_texture_density_range: tuple[float, float] = (0.02, 0.1)
    low_texture_plain_fraction: float = Field(0.5, ge=0.0, le=1.0)
    #: Density of the walls' and floor's texture (plain walls in some trials: the kind "uniform" is drawn too).
    background_density_range: tuple[float, float] = (0.05, 1.0)
    #: Trials with a second pole, and of those the fraction behind the first (the rest beside it).
    second_obstacle_fraction: float = Field(0.3, ge=0.0, le=1.0)
    second_behind_fraction: float = Field(0.5, ge=0.0, le=1.0)
    #: A second pole behind: this far beyond the first along the course, m, within this of the course sideways, m.
    second_behind_along_range_m: tuple[float, float] = (1.5, 3.0)
    second_behind_lateral_range_m: tuple[float, float] = (-1.0, 1.0)
    #: A second pole beside: this gap between the two poles' surfaces, m, within this of the first along the course.
    second_beside_gap_range_m: tuple[float, float] = (0.6, 2.0)
    second_beside_along_range_m: tuple[float, float] = (-0.5, 0.5)

    @model_validator(mode="after")
    def _check_ranges(self):
        for name, value in self:
            if isinstance(value, tuple) and value[0] > value[1]:
                raise ValueError(f"{name} = {list(value)}: the lower bound must not exceed the upper")
        if min(self.pole_diameter_range_m) <= 0.0 or min(self.speed_range_mps) <= 0.0:
            raise ValueError("pole_diameter_range_m and speed_range_mps must be positive")
        if min(self.arena_size_range_m) < 6.0:
            raise ValueError(f"arena_size_range_m = {list(self.arena_size_range_m)}: an arena under 6 m does not hold "
                             f"the start and the pole")
        for name in ("dark_brightness_range", "light_brightness_range", "textured_density_range",
                     "low_texture_density_range", "background_density_range"):
            low, high = getattr(self, name)
            if not 0.0 <= low <= high <= 1.0:
                raise ValueError(f"{name} = [{low}, {high}]: a brightness or density is in [0, 1]")
        return self


class ScenarioSettings(Section):
    """The closed-loop flight at a pole (faithpilot.sim.scenario) and the ranges its campaigns draw from."""

    #: Scene (faithpilot/sim/scenes/<name>.toml, or a path) with the arena and its pole(s); the start is placed
    #: relative to the scene's first pole.
    scene: str = "arena_one_pole"
    #: Scene of the low-texture trials (`--low-texture`): the paper's plain pole.
    low_texture_scene: str = "arena_low_texture"
    #: Start distance from the pole along the course, m.
    start_distance_m: float = Field(5.0, gt=0.5, le=50.0)
    start_height_m: float = Field(1.0, gt=0.1, le=10.0)
    #: Speed at the start and in cruise, m/s (the vehicle's drag is set so cruise pitch holds it).
    cruise_speed_mps: float = Field(1.5, gt=0.1, le=10.0)
    #: Width swept by the vehicle (props included), m: a course passing the pole closer than
    #: pole radius + half this is a collision course.
    vehicle_width_m: float = Field(0.5, gt=0.0, le=3.0)
    #: The flight ends this far past the pole along the course, m.
    end_past_pole_m: float = Field(0.3, ge=0.0, le=20.0)
    #: Longest flight, s (a no-decision flight stops here).
    max_duration_s: float = Field(12.0, gt=0.5, le=600.0)
    #: Virtual time (--fast): a batch's decision reaches the flight core this long after the batch's end, ms.
    #: Default: the p99 of `faithpilot bench latency` (last event of a batch to the RC frame at the simulated iNav,
    #: 26.8 ms at 1 M events/s; p50 22.6 ms), so that campaigns fly at the latency measured, not at the pipeline's
    #: compute time alone (`faithpilot bench batch`: about 9 ms per 20 ms batch).
    pipeline_latency_ms: float = Field(27.0, ge=0.0, le=100.0)
    #: Virtual time: the camera is read (one USB transfer's worth of events and IMU) this often, ms.
    camera_read_ms: float = Field(5.0, gt=0.0, le=50.0)
    #: TFMini frame rate of the simulated lidar, Hz (the sensor's default is 100).
    tfmini_rate_hz: float = Field(100.0, ge=1.0, le=1000.0)
    #: Factor on every texture density of the scene (1 = the scene's own; lower = plainer surfaces).
    texture_density: float = Field(1.0, gt=0.0, le=10.0)
    #: Multiplier on the event simulator's background noise rate.
    noise_scale: float = Field(1.0, ge=0.0, le=100.0)
    # -- campaign randomisation (uniform ranges) ---------------------------------------------------------------
    collision_fraction: float = Field(0.6, ge=0.0, le=1.0)
    start_distance_range_m: tuple[float, float] = (4.0, 5.5)
    heading_range_deg: tuple[float, float] = (-30.0, 30.0)
    speed_range_mps: tuple[float, float] = (1.0, 2.0)
    #: Near passes clear the vehicle's swept width by this much (gap between prop tip and pole surface), m.
    near_pass_clearance_range_m: tuple[float, float] = (0.3, 1.5)
    texture_density_range: tuple[float, float] = (0.6, 1.5)
    #: Density factor range on the low-texture scene.
    low_texture_density_range: tuple[float, float] = (0.5, 2.0)
    noise_scale_range: tuple[float, float] = (0.5, 3.0)
    #: Relative spread of the event contrast threshold between trials (±).
    contrast_spread: float = Field(0.2, ge=0.0, le=0.9)
    #: The family of scenes of `--family` campaigns.
    family: SceneFamilySettings = SceneFamilySettings()

    @model_validator(mode="after")
    def _check_ranges(self):
        for name in (
            "start_distance_range_m", "heading_range_deg", "speed_range_mps", "near_pass_clearance_range_m",
            "texture_density_range", "low_texture_density_range", "noise_scale_range",
        ):
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(f"{name} = [{low}, {high}]: the lower bound must not exceed the upper")
        if min(self.speed_range_mps) <= 0.0 or min(self.start_distance_range_m) <= 0.0:
            raise ValueError("speed_range_mps and start_distance_range_m must be positive")
        return self


class SimSettings(Section):
    """The whole of sim.toml."""

    #: Seed of the simulator (scenes' noise, sensor noise, campaign draws).
    seed: int = 1
    events: EventSimSettings = EventSimSettings()
    imu: ImuSimSettings = ImuSimSettings()
    vehicle: VehicleSettings = VehicleSettings()
    scenario: ScenarioSettings = ScenarioSettings()


class SimConfig(FaithpilotConfig):
    """A simulated flight's configuration: the flight's (config.toml) and the simulator's (sim.toml) as `.sim`.
    The flight code it is handed to reads only the flight's sections."""

    sim: SimSettings = SimSettings()


def load_sim_settings(path: str | Path | None = None) -> SimSettings:
    """Load and validate a sim.toml; `None` gives the built-in defaults (equal to the shipped sim.toml)."""
    if path is None:
        return SimSettings()
    return parse_model(SimSettings, read_toml(path), str(path))


def load_sim_config(config_path: str | Path | None = None, sim_path: str | Path | None = None) -> SimConfig:
    """The flight's config file and the simulator's, each validated on its own (an error names its file)."""
    return SimConfig(**dict(load_config(config_path)), sim=load_sim_settings(sim_path))
