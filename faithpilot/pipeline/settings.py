"""Tunables of the vision pipeline ([pipeline.*] in config.toml). Reference values are the authors' (tudelft/faith)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from faithpilot.settings_base import Section


class NoiseSettings(Section):
    #: Per-pixel refractory period across both polarities, µs: an event closer than this to the pixel's last
    #: accepted event is dropped. 0 disables it. Reference: 200 000 µs.
    refractory_us: int = Field(1_000, ge=0, le=1_000_000)
    #: Background-activity filter: an event survives only if a neighbour (8-connected) fired within this window, µs.
    #: 0 disables the filter. Reference: none (the authors had no such filter).
    background_window_us: int = Field(20_000, ge=0, le=1_000_000)


class FlowSettings(Section):
    #: Neighbourhood radius of the local plane fit, px (2 -> 5x5). Reference: 2.
    radius_px: int = Field(2, ge=1, le=5)
    #: Minimum points in the fit, centre included. Reference: 8.
    min_points: int = Field(8, ge=3, le=121)
    #: Oldest neighbour timestamp used, µs. Reference: 1 500 000.
    max_age_us: int = Field(1_500_000, ge=1_000, le=10_000_000)
    #: Gap cut: the neighbours sorted by age are truncated at the first jump between consecutive ages larger than
    #: this factor times the age of the min_points-th youngest point (the local time per pixel). Reference: 4
    #: (against the first non-collinear neighbour's age, which jitter makes fragile on oblique edges).
    gap_factor: float = Field(4.0, ge=1.0, le=100.0)
    #: Normalised mean squared error accepted after the outlier refit. Reference: 0.0625 (= 0.25^2).
    max_nmse: float = Field(0.0625, gt=0.0, le=10.0)
    #: Outlier-rejection refits (the worst point dropped each time). Reference: 1.
    outlier_refits: int = Field(3, ge=0, le=5)
    #: Largest accepted normal-flow speed, px/s. Reference: 20 normalised units/s = ~4300 px/s.
    max_speed_px_per_s: float = Field(4300.0, gt=0.0, le=1e6)
    #: Smallest accepted normal-flow speed, px/s (slower fits are stale surfaces).
    min_speed_px_per_s: float = Field(1.0, ge=0.0, le=1e4)
    #: Degenerate-patch cut: the determinant of the fit points' centred position scatter (Sxx*Syy - Sxy^2) must reach
    #: this, px^4. Reference: 1e-8 in normalised units^4, i.e. x f^4 (f ~ 212.6 px, f^4 ~ 2.0e9) ~ 20 px^4.
    min_determinant_px4: float = Field(20.0, ge=0.0, le=1e6)
    #: An event within burst_sweeps times the pixel's last fitted crossing time (1 / speed) of its previous
    #: same-polarity event, and within burst_gap_us, µs, with no event of the other polarity since, is a repeat of
    #: the same edge crossing (bursts chain): it is not fitted and does not restamp the pixel. burst_gap_us = 0
    #: disables. A real DAVIS240C pixel fires its repeats about one crossing time apart (0.6-1.7 crossings for half
    #: of them on the roll recording), so a slow edge's burst lasts hundreds of ms.
    burst_gap_us: int = Field(300_000, ge=0, le=1_000_000)
    burst_sweeps: float = Field(5.0, ge=0.0, le=100.0)
    #: Load shedding of the plane fit, fits per second of the flight's batches (pipeline.batch_ms): a batch of more
    #: events (after the noise filter) than this rate times its length fits only an even stride of about that many,
    #: every event still updating the time maps (thinning the events themselves starves the fits of neighbours);
    #: the others are counted as flow.fits_shed. A rate, not a count per batch, so that the pipeline's CPU share
    #: stays bounded whatever batch_ms is. 0 = fit every event.
    max_fits_per_s: float = Field(300_000.0, ge=0.0, le=1e9)
    #: Smallest accepted coefficient of determination of the plane fit (1 - residual / total variance of the
    #: patch's ages), after the outlier refits; dimensionless, 0 disables. Unlike max_nmse it does not depend on
    #: how old the patch is, so a slow edge's noisy, flattened fit is refused as a fast one's is. Reference: none.
    min_plane_r2: float = Field(0.9, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _check_points_fit_in_patch(self):
        patch = (2 * self.radius_px + 1) ** 2
        if self.min_points > patch:
            raise ValueError(f"min_points = {self.min_points}: more than the {patch} pixels of a radius_px = {self.radius_px} patch")
        return self


def _mapping_determinant(axes: tuple[str, str, str]) -> int:
    """+1 for a rotation, -1 for a mirror: the sign of the permutation times the product of the signs."""
    order = ["xyz".index(a[1]) for a in axes]
    inversions = sum(order[i] > order[j] for i in range(3) for j in range(i + 1, 3))
    signs = 1
    for a in axes:
        signs *= -1 if a[0] == "-" else 1
    return signs * (-1) ** inversions


class DerotationSettings(Section):
    enabled: bool = True
    #: Camera optical axes (x right, y down, z forward) as signed IMU axes: "+x", "-z", ...
    #: Default: the DVS240's IMU as measured on the ODA recording (x left, y up, z along the lens).
    camera_from_imu: tuple[str, str, str] = ("-x", "-y", "+z")
    #: Gyro rates are averaged over this window ending at the batch's last event, µs (the requested window is
    #: clipped to it); 0 averages over the whole requested window.
    gyro_window_us: int = Field(10_000, ge=0, le=1_000_000)

    @model_validator(mode="after")
    def _check_axes(self):
        axes = [a[1:] for a in self.camera_from_imu]
        if sorted(axes) != ["x", "y", "z"] or any(a[0] not in "+-" for a in self.camera_from_imu):
            raise ValueError(
                f"camera_from_imu = {list(self.camera_from_imu)}: must name each of x, y, z once with a sign, e.g. ['-x', '-y', '+z']"
            )
        if _mapping_determinant(self.camera_from_imu) < 0:
            raise ValueError(
                f"camera_from_imu = {list(self.camera_from_imu)} is a mirror image, which no gyro can be: "
                "flip one more or one fewer sign"
            )
        return self


class GyroBiasSettings(Section):
    """The gyro's zero-rate bias, estimated while the vehicle is disarmed and still (pipeline.gyro_bias)."""

    enabled: bool = True
    #: Stillness is judged over consecutive windows of this length, ms. iNav: 2000 (CALIBRATING_GYRO_TIME_MS).
    window_ms: float = Field(1000.0, ge=100.0, le=10_000.0)
    #: A window is still when the gyro's standard deviation over it is at most this on every axis, rad/s. iNav: 32
    #: raw counts (gyro_calib_noise_limit, once moron_threshold), about 1.95 °/s = 0.034 rad/s at 16.4 counts per °/s;
    #: here 0.57 °/s, about five times a DAVIS240C's sample noise (0.12 °/s on the x and z axes of the lateral-boxes
    #: recording), so a wobble of a degree per second is not taken for bias.
    max_gyro_std_radps: float = Field(0.01, gt=0.0, le=1.0)
    #: ... and the window's mean accelerometer magnitude is within this of standard gravity, m/s². iNav: no such test.
    accel_tolerance_mps2: float = Field(0.5, gt=0.0, le=5.0)
    #: ... and it holds at least this many samples (an IMU that stalled gives no estimate).
    min_samples: int = Field(100, ge=2, le=100_000)
    #: The estimate is the mean of the still windows until they span this, s; then each still window moves it
    #: towards its own mean by 1 - exp(-window / this) (the bias drifts with temperature). 0: the newest still
    #: window's mean replaces it.
    time_constant_s: float = Field(30.0, ge=0.0, le=3600.0)


class FoeSettings(Section):
    method: Literal["faith", "nesw", "intersections", "halfplanes"] = "faith"
    #: RANSAC iterations of FAITH. Reference: 50 (C++ on the drone), 100 (MATLAB / paper).
    iterations: int = Field(100, ge=1, le=10_000)
    #: Stop events that end one FAITH iteration (an event: the pass's cumulative count of illegal intersections
    #: equals the hull's rule count, the reference's rule). Reference: 1.
    max_failures: int = Field(1, ge=1, le=100)
    #: Geometric tolerance of the half-plane tests, px. Reference: 2.2e-12.
    tolerance: float = Field(2.2e-12, gt=0.0, le=1.0)
    #: At most this many flow vectors per estimate (a random subset beyond it).
    max_vectors: int = Field(2000, ge=10, le=1_000_000)
    #: Seed of the estimator's RNG (batch k of a run uses seed + k); none draws from the OS. Reference: 5489.
    seed: int | None = Field(5489, ge=0)
    #: FAITH answers the centre of the feasible region left by every vector consistent with its best hull, instead
    #: of the centre of that hull (a handful of vectors). Closed-loop recordings: median |y error| 29.7 -> 15.6 px,
    #: but more false alarms with the point tests of pipeline.decision (3/8 near passes against 1/8), so off.
    #: Reference: false (the hull's bounding-box centre).
    region_centre: bool = False
    #: Fall back to the vector-intersection estimate (flagged low confidence) when the FAITH area is unbounded.
    #: Off: it made normal-flow FOE worse (sparse-edge bench 11.7° -> 13.2°) and changed no closed-loop decision.
    fallback_when_unbounded: bool = False
    #: Fewer valid (finite, non-zero) vectors than this: the estimate is flagged low confidence.
    min_vectors: int = Field(10, ge=1, le=100_000)
    #: Vector intersections (Buczko & Willert): RANSAC pair draws. Reference: 100.
    intersection_iterations: int = Field(100, ge=1, le=100_000)
    #: Vector intersections: inlier distance of a flow line from the proposal, px. Reference: undefined.
    intersection_threshold_px: float = Field(5.0, gt=0.0, le=1000.0)
    #: Half-plane map (Clady et al.): time constant of the vote decay between calls, s. Reference: one e-fold per call.
    halfplane_decay_s: float = Field(0.05, gt=0.0, le=100.0)
    #: Constant-velocity Kalman filter on the FOE across batches.
    kalman_enabled: bool = False
    #: Std of the FOE's image acceleration (white), px/s^2.
    kalman_process_noise_px_per_s2: float = Field(2000.0, gt=0.0)
    #: Std of one FOE estimate, px.
    kalman_measurement_noise_px: float = Field(10.0, gt=0.0)
    #: A low-confidence estimate's std is kalman_measurement_noise_px times this.
    kalman_low_confidence_factor: float = Field(5.0, ge=1.0, le=1000.0)


class TtcSettings(Section):
    #: TTC above this is clipped, s. Reference: 3000 raw units ~ 14 s.
    max_s: float = Field(10.0, gt=0.0, le=1000.0)
    #: Vectors within this distance of the FOE give no TTC (division by ~0), px.
    min_foe_distance_px: float = Field(3.0, ge=0.0, le=100.0)


class HorizonSettings(Section):
    """Which vectors lie under the flight level (pipeline.horizon): clustering leaves them out."""

    #: Vectors seen more than this below the horizon (the floor, whatever is under the vehicle) do not enter
    #: clustering, deg; 90 (the default) keeps every vector. On the family's tuning seeds a cut trades avoidances
    #: for fewer misreads (docs/scene_family.md). Reference: none (every vector is clustered).
    max_below_deg: float = Field(90.0, ge=0.0, le=90.0)
    #: Time constant of the low-pass on the accelerometer's specific force, whose opposite is "down", ms; 0 = each
    #: batch's mean alone. A propeller's vibration averages out; an acceleration tilts it for about this long.
    time_constant_ms: float = Field(200.0, ge=0.0, le=10_000.0)
    #: No cut while the low-passed specific force is off standard gravity by more than this (accelerating), m/s².
    accel_tolerance_mps2: float = Field(2.0, gt=0.0, le=9.8)


class ClusteringSettings(Section):
    #: DBSCAN radius on (x/width, y/height, ttc_weight * z-scored TTC). At 0.2 (48 px of x) the pole merged with the
    #: floor and walls beside it into boxes that held a near pass's FOE; at 0.1 it split into its two silhouettes,
    #: neither of whose boxes holds the FOE between them. Paper: 0.2.
    eps: float = Field(0.15, gt=0.0, le=10.0)
    #: DBSCAN core-point count. Paper: 20 (reference code: 10 neighbours + itself).
    min_samples: int = Field(20, ge=2, le=10_000)
    #: Weight of the z-scored TTC axis against the normalised image axes.
    ttc_weight: float = Field(1.0, ge=0.0, le=100.0)
    #: Weight of the normalised y axis: below 1 joins the vertical fragments of an upright obstacle (0.7: first
    #: collision on the analytic approach of test_app_e2e 0.84 s -> 0.54 s; recorded near passes still 0/8 false
    #: alarms, 2/8 at 0.5). Reference: 0 (x only).
    y_weight: float = Field(0.7, ge=0.0, le=100.0)
    #: Flow vectors faster than mean + this many std are dropped before clustering. Reference: 2.
    magnitude_outlier_std: float = Field(2.0, gt=0.0, le=100.0)
    #: DBSCAN runs on at most this many vectors (an even stride through the batch); the rest join the cluster of
    #: their nearest core point within eps; min_samples is scaled by the sample fraction (same density cut, floor 2).
    #: Reference: no cap.
    max_points: int = Field(1000, ge=50, le=100_000)
    #: DBSCAN implementation (pipeline.clustering.dbscan): "grid" = exact DBSCAN in numba on a grid of eps-wide
    #: cells, "sklearn" = scikit-learn's (the reference; same core points and clusters, ms of fixed cost per call).
    backend: Literal["grid", "sklearn"] = "grid"


class ObstacleSettings(Section):
    #: Join the two silhouettes of a plain upright obstacle into one box, with the FOE x and TTC of their flow
    #: magnitudes (pipeline.obstacles.join_silhouettes). A pole with no texture shows events only at its two
    #: silhouettes, which DBSCAN keeps apart; neither box holds the FOE between them, and when the course passes just
    #: outside the pole both edges move the same way, so their half-planes leave the FOE unbounded. Reference: none.
    join_silhouettes: bool = True
    #: A cluster is a silhouette when its box is at most this wide for its height (width / height).
    silhouette_max_aspect: float = Field(0.2, gt=0.0, le=1.0)
    #: Silhouettes join when their heights overlap by at least this fraction of the shorter one's ...
    silhouette_min_y_overlap: float = Field(0.5, ge=0.0, le=1.0)
    #: ... the horizontal gap between them is at most this, px ...
    silhouette_max_gap_px: float = Field(120.0, ge=0.0, le=1000.0)
    #: ... each has at least this many vectors on a vertical edge (|u| > 2 |v|), and the two edges' motions are an
    #: expansion (pipeline.obstacles.pair_expansion).
    silhouette_min_vectors: int = Field(5, ge=1, le=10_000)
    #: Only silhouettes more than this many sensor columns (px) inside the left and right edges of the view pair:
    #: at the border a silhouette may be a wider obstacle's inner edge, its outer edge out of view.
    silhouette_border_px: int = Field(10, ge=0, le=100)
    #: Fit the priority obstacle's own FOE x and TTC to the flow magnitudes of its vertical edges (obstacles.
    #: fit_priority_expansion), for the decision's expansion test; with at least this many vectors on vertical edges.
    fit_cluster_expansion: bool = True
    fit_min_vectors: int = Field(10, ge=2, le=10_000)
    #: A silhouette with no partner cluster may pair with a column of unclustered vertical-edge vectors beside it:
    #: the pole's slow edge next to the FOE (pipeline.obstacles._loose_edge_pair).
    silhouette_loose_edges: bool = True
    #: Width of that column, px.
    silhouette_loose_edge_width_px: float = Field(6.0, gt=0.0, le=100.0)
    #: ... holding at least this fraction of the unclustered vertical-edge vectors beside the silhouette ...
    silhouette_loose_edge_min_share: float = Field(0.5, ge=0.0, le=1.0)
    #: ... spanning at least this fraction of the silhouette's height, and moving at most this fraction of the
    #: silhouette's horizontal speed (the edge next to the FOE is the slow one).
    silhouette_loose_edge_min_spread: float = Field(0.2, ge=0.0, le=1.0)
    silhouette_loose_edge_max_speed_ratio: float = Field(0.1, ge=0.0, le=1.0)


class FoeInBoxSettings(Section):
    """Rule foe_in_box (pipeline.decision): FAITH's FOE lies in the priority cluster's widened box."""

    #: What counts as the FOE inside the box: "region" = a bounded, confident point, else FAITH's whole feasible FOE
    #: region; "confident" = only a bounded, confident point; "point" = any point estimate. Reference: "point".
    hit_test: Literal["region", "confident", "point"] = "region"


class SilhouettePairSettings(Section):
    """The silhouette-pair rules (pipeline.decision), for a priority obstacle that is a SilhouettePair."""

    #: consecutive_batches hits of the pair's own FOE within this many batches collide (not in a row: the pair shows
    #: only in some batches).
    window_batches: int = Field(15, ge=1, le=1000)
    #: Rule pair_in_faith_region: the pair's FOE x lies within this of the x range of FAITH's feasible region (when
    #: it has one), px.
    region_tolerance_px: float = Field(10.0, ge=0.0, le=1000.0)


class RollSettings(Section):
    """The side of the roll, once the rules have found a collision (pipeline.decision)."""

    #: "ttc" = towards the cluster with the highest mean TTC, "foe_side" = away from the priority obstacle, to the
    #: side of its centre where the FOE is. Reference: "ttc".
    rule: Literal["ttc", "foe_side"] = "foe_side"
    #: "foe_side": when the FOE's mean offset from the obstacle's centre over the voting hits is under this many
    #: half-widths of its box, the side is the farther one (the "ttc" rule's) if most of them agree. Reference: none.
    min_offset: float = Field(0.25, ge=0.0, le=1.0)
    #: The roll is voted over the hits of this many batches, the last one included (at least the run of
    #: consecutive_batches hits). Reference: none (the first hit's choice, latched).
    vote_window_batches: int = Field(25, ge=1, le=1000)


class DecisionSettings(Section):
    """The decision's shared settings (the widened box, the TTC threshold, the count of hits) and one section per
    rule that has settings of its own."""

    #: The priority obstacle's box is widened by this fraction of its width on each side. Reference: 1.0 (x only).
    box_margin: float = Field(0.5, ge=0.0, le=10.0)
    #: ... but by at most this, px: the margin stands for the vehicle's half-width beside a pole, and a wide
    #: cluster (a wall seen obliquely) is no wider a danger for being wide.
    box_margin_max_px: float = Field(20.0, ge=0.0, le=1000.0)
    #: ... or, when more, the vehicle's half-width (m) at the obstacle's depth, its TTC times this speed (m/s).
    vehicle_half_width_m: float = Field(0.25, ge=0.0, le=10.0)
    cruise_speed_mps: float = Field(1.5, gt=0.0, le=50.0)
    #: Collision when the priority obstacle's mean TTC is under this, s. Reference: 7.0 cluster units ~ 3.3 s.
    ttc_threshold_s: float = Field(2.5, gt=0.0, le=100.0)
    #: Consecutive colliding batches needed. Reference: 2 (col_timer > 1).
    consecutive_batches: int = Field(3, ge=1, le=100)
    #: No collision until the event stream has run this long since it started, or resumed after a gap this long, ms:
    #: the time surfaces start empty, and their first flow overstates speeds. Reference: none.
    warmup_ms: float = Field(200.0, ge=0.0, le=10_000.0)
    foe_in_box: FoeInBoxSettings = FoeInBoxSettings()
    silhouette_pair: SilhouettePairSettings = SilhouettePairSettings()
    roll: RollSettings = RollSettings()

    @model_validator(mode="after")
    def _check_the_vote_holds_the_run(self):
        if self.roll.vote_window_batches < self.consecutive_batches:
            raise ValueError(f"roll.vote_window_batches = {self.roll.vote_window_batches}: fewer than the "
                             f"consecutive_batches = {self.consecutive_batches} hits of a run")
        return self


class PipelineSettings(Section):
    #: Time slice of events per batch, ms.
    batch_ms: float = Field(20.0, ge=10.0, le=50.0)
    #: Where the pipeline runs: "thread" (a worker thread of the flight process; its Python glue holds the
    #: interpreter lock the control loop needs) or "process" (a worker process fed through a shared-memory ring,
    #: faithpilot.pipeline_worker).
    runner: Literal["thread", "process"] = "thread"
    #: Process runner: the worker process raises its niceness by this much at start, so that on a busy core the
    #: control loop gets the CPU before the pipeline (a thread cannot be told apart this way by the unit's Nice=).
    #: 0 = the flight process's niceness.
    worker_niceness: int = Field(0, ge=0, le=19)
    #: Load shedding, events per batch: a batch of more keeps an even stride of exactly this many
    #: (faithpilot.queues.shed_events, counted as pipeline.events_shed), so that its cost is bounded whatever the rate.
    max_events_per_batch: int = Field(40_000, ge=1_000, le=10_000_000)
    #: An event this much older than the newest one seen means the camera's clock restarted (a replug), ms.
    timestamp_reset_ms: float = Field(50.0, ge=1.0, le=10_000.0)
    #: FOE, TTC, clustering and obstacles run on the derotated flow of the last flow_window_ms (this batch's and the
    #: batches' before it within that span), ms; 0 = this batch only (pipeline.flow_window).
    flow_window_ms: float = Field(100.0, ge=0.0, le=1_000.0)
    #: Load shedding after the window: FOE, TTC, clustering and obstacles see at most this many of its vectors, an
    #: even stride (counted as pipeline.window_vectors_shed), so that their cost is bounded on a dense scene.
    max_window_vectors: int = Field(16_000, ge=100, le=10_000_000)
    noise: NoiseSettings = NoiseSettings()
    flow: FlowSettings = FlowSettings()
    derotation: DerotationSettings = DerotationSettings()
    gyro_bias: GyroBiasSettings = GyroBiasSettings()
    foe: FoeSettings = FoeSettings()
    ttc: TtcSettings = TtcSettings()
    horizon: HorizonSettings = HorizonSettings()
    clustering: ClusteringSettings = ClusteringSettings()
    obstacles: ObstacleSettings = ObstacleSettings()
    decision: DecisionSettings = DecisionSettings()
