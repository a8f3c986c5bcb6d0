"""The sections of the configuration (every one but the whole `EpisodeConfig`, intersect.config):
each field's default with its unit and range beside it (intersect.schema.setting)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from intersect import paper
from intersect.schema import DIMENSIONLESS, HOUR, PROBABILITY, Range, at_least, positive, setting


@dataclass(frozen=True)
class IDMConfig:
    """SUMO's IDM parameters for the other drivers (Treiber et al. 2000)."""

    accel: float = setting(2.6, positive(20.0, "m/s^2"))  # maximum acceleration
    decel: float = setting(4.5, positive(20.0, "m/s^2"))  # comfortable deceleration
    emergency_decel: float = setting(9.0, positive(50.0, "m/s^2"))
    tau: float = setting(1.0, positive(10.0, "s"))  # desired time headway
    min_gap: float = setting(2.5, at_least(0.0, 50.0, "m"))
    delta: float = setting(4.0, positive(20.0, DIMENSIONLESS))  # acceleration exponent
    speed_factor: float = setting(1.0, positive(3.0, DIMENSIONLESS))  # desired speed = speed_factor * speed limit
    speed_dev: float = setting(0.1, at_least(0.0, 1.0, DIMENSIONLESS))  # spread of speed_factor across drivers
    length: float = setting(5.0, Range(1.0, 30.0, unit="m"))
    width: float = setting(1.8, Range(0.5, 5.0, unit="m"))
    # SUMO actionStepLength, how often a driver revises its speed
    reaction_time: float = setting(0.5, positive(10.0, "s"))
    # SUMO jmIgnoreJunctionFoeProb of every driver of the "idm" type: at each look, the probability
    # of not seeing a car already on the junction. Kept for old recordings and configs; a mix of
    # driver kinds is `world.kinds` (docs/drivers.md).
    ignore_junction_foe_prob: float = setting(0.0, PROBABILITY)


KINDS: tuple[str, ...] = ("yielding", "blind", "distracted")  # driver kinds, in the order of every kind array


@dataclass(frozen=True)
class DriverKindsConfig:
    """Beyond the paper: the mix of driver kinds on the main road (docs/drivers.md). Each arriving
    driver's kind is drawn by SUMO (a vTypeDistribution, from the episode's SUMO seed): `yielding`
    brakes for a car already on the junction (SUMO's default), `blind` never sees it
    (jmIgnoreJunctionFoeProb = 1), `distracted` overlooks it at each look with probability
    `distracted_ignore` (jmIgnoreJunctionFoeProb = distracted_ignore, SUMO draws it every action
    step), so it yields, but late. The rest of the drivers yield. All zero: today's world exactly."""

    blind: float = setting(0.0, PROBABILITY)  # share of blind drivers
    distracted: float = setting(0.0, PROBABILITY)  # share of distracted drivers
    distracted_ignore: float = setting(0.5, PROBABILITY)  # a distracted driver's jmIgnoreJunctionFoeProb

    def shares(self) -> tuple[float, ...]:
        """The prior over KINDS: (yielding, blind, distracted)."""
        return (1.0 - self.blind - self.distracted, self.blind, self.distracted)

    @property
    def mixed(self) -> bool:
        """Whether any driver is of another kind than yielding (else the world is today's)."""
        return self.blind > 0.0 or self.distracted > 0.0


@dataclass(frozen=True)
class WorldConfig:
    """The T-junction and its traffic (Table I)."""

    # probability per second that a vehicle enters, both directions together
    density: float = setting(paper.DENSITY, Range(0.0, 1.0, low_open=True, unit="vehicles/s"))
    speed_limit: float = setting(13.88, positive(70.0, "m/s"))  # main and minor road
    # from the junction centre to each end of the main road
    main_road_length: float = setting(150.0, at_least(30.0, 5000.0, "m"))
    # from the junction centre to the minor road's end
    minor_road_length: float = setting(60.0, at_least(20.0, 5000.0, "m"))
    lane_width: float = setting(3.2, at_least(2.0, 10.0, "m"))
    step_length: float = setting(0.05, Range(0.001, 1.0, unit="s"))  # SUMO step
    warmup: float = setting(40.0, at_least(0.0, HOUR, "s"))  # of traffic simulated before the ego appears
    timeout: float = setting(60.0, positive(HOUR, "s"))  # episode ends as a timeout after this long
    # the ego's rear must be past the junction exit for success
    goal_margin: float = setting(5.0, at_least(0.0, 100.0, "m"))
    ego_length: float = setting(4.5, Range(1.0, 20.0, unit="m"))
    ego_width: float = setting(1.8, Range(0.5, 5.0, unit="m"))
    idm: IDMConfig = field(default_factory=IDMConfig)
    kinds: DriverKindsConfig = field(default_factory=DriverKindsConfig)
    # Beyond the paper: static occluders at the junction's corners (intersect.occlusion,
    # docs/occlusion.md), drawn per episode from a preset distribution; "none" is the paper's open
    # junction; "urban_traffic" is "urban" with the other cars' bodies hiding what is behind them.
    occlusion: Literal["none", "icra2018", "urban", "urban_traffic"] = "none"


@dataclass(frozen=True)
class OcclusionConfig:
    """On an occluded junction (`world.occlusion`, a preset of the obstacles' distribution,
    intersect.occlusion.PRESETS): the belief over what the sensor cannot see, what the planners
    imagine behind the obstacles, and the creep-and-go rule."""

    # The belief: an unseen track is predicted on until its position's standard deviation exceeds
    # this; hidden cars ("phantoms") may stand wherever a lane is out of sight, at the traffic's density.
    coast_sigma: float = setting(5.0, at_least(0.0, 1000.0, "m"))
    phantoms: int = setting(8, at_least(0, 1000, "cars"))  # most hidden cars drawn per lane per decision
    # What the planners imagine behind the obstacles, beside the belief's tracks: "particles" (the
    # default, chosen on run seeds 3, 5, 7: docs/occlusion.md), hidden cars each of pomcpow's
    # particles draws from the birth model over the occluded stretches, observed in the search only
    # once in the imagined ego's sight (intersect.planner.hidden; pomcp takes this decision's draw);
    # "edge", a car at each lane's occlusion edge at the speed limit (the worst case nearest the
    # junction); "births", this decision's hidden cars drawn from the birth model (one draw, shared
    # by every particle); "none", nothing.
    planner_phantoms: Literal["none", "edge", "births", "particles"] = "particles"
    # The creep-and-go rule (policy "creep"): creep at creep_speed until the main road is in sight
    # for (ttc.threshold + view_margin) s of travel at the speed limit on each lane, or the ego's
    # front is creep_limit m past the stop line; then the TTC rule, counting a car at each lane's
    # occlusion edge at the speed limit.
    creep_speed: float = setting(1.5, positive(20.0, "m/s"))
    # past the stop line (the front at the main road's kerb)
    creep_limit: float = setting(4.5, at_least(0.0, 20.0, "m"))
    view_margin: float = setting(1.0, at_least(0.0, 100.0, "s"))


@dataclass(frozen=True)
class SensorConfig:
    """Measurement noise of Table I; the ego's own state is exact, orientation exact."""

    sigma_p: float = setting(0.1, at_least(0.0, 100.0, "m"))  # position noise (x and y)
    sigma_v: float = setting(0.1, at_least(0.0, 100.0, "m/s"))  # speed noise
    # other cars farther than this from the junction centre are not seen
    range: float = setting(100.0, positive(10000.0, "m"))


@dataclass(frozen=True)
class BeliefConfig:
    """IMM tracker (Section II-B.5): CV and CA Kalman filters, switching matrix p."""

    # sigma_cv, sigma_ca, p_stay: fitted on SUMO traffic by `intersect fit-belief` (docs/belief.md)
    sigma_cv: float = setting(0.05, positive(100.0, "m/s^2/sqrt(Hz)"))  # spectral density of the CV white noise
    sigma_ca: float = setting(0.5, positive(100.0, "m/s^3/sqrt(Hz)"))  # spectral density of the CA white-noise jerk
    # probability a model persists over one 0.25 s step (p_ii)
    p_stay: float = setting(0.95, Range(0.0, 1.0, low_open=True, unit=DIMENSIONLESS))
    # The measurement noise the IMM assumes, as a multiple of the sensor's (sensor.sigma_p, sigma_v):
    # 1 = the noise the sensor truly has; below 1 the belief trusts its measurements more than they
    # deserve and its stated uncertainty is too small (a belief wrong by construction, docs/metrics.md).
    noise_scale: float = setting(1.0, positive(100.0, DIMENSIONLESS))
    horizons: int = setting(15, at_least(1, 200, "steps"))  # prediction horizons in planner steps
    prediction_dt: float = setting(0.25, Range(0.01, 10.0, unit="s"))  # per horizon step
    # Beyond the paper: the belief over each driver's kind (intersect.planner.kinds, docs/drivers.md), kept
    # while the world's mix has drivers of another kind than yielding; prior: world.kinds' shares.
    # Bayes on each car's measured acceleration against what each kind would do given the ego.
    # spread of a driver's acceleration about its kind's model
    kind_sigma_a: float = setting(1.0, positive(100.0, "m/s^2"))
    # per decision, the share of the posterior pulled back to the prior
    kind_forgetting: float = setting(0.02, PROBABILITY)


@dataclass(frozen=True)
class TTCConfig:
    """Time-to-collision threshold policy (Section IV-C)."""

    threshold: float = setting(paper.TTC_THRESHOLD, positive(100.0, "s"))
    consecutive: int = setting(2, at_least(1, 1000, "decisions"))  # in a row above threshold before crossing
    period: float = setting(0.1, positive(10.0, "s"))  # between decisions


@dataclass(frozen=True)
class RewardConfig:
    """Reward model (Table III)."""

    collision: float = setting(-2000.0, Range(-1e6, 1e6, unit=DIMENSIONLESS))
    accelerate: float = setting(-4.98, Range(-1e6, 1e6, unit=DIMENSIONLESS))  # action +2 m/s^2
    maintain: float = setting(-4.99, Range(-1e6, 1e6, unit=DIMENSIONLESS))  # action 0
    moderate_brake: float = setting(-5.0, Range(-1e6, 1e6, unit=DIMENSIONLESS))  # action -2
    strong_brake: float = setting(-5.02, Range(-1e6, 1e6, unit=DIMENSIONLESS))  # action -4
    crossing: float = setting(100.0, Range(-1e6, 1e6, unit=DIMENSIONLESS))


@dataclass(frozen=True)
class PlannerConfig:
    """POMCP with progressive widening (Table II)."""

    queries: int = setting(2000, at_least(1, 100_000, "queries"))
    depth: int = setting(15, at_least(1, 200, "steps"))
    exploration: float = setting(20.0, at_least(0.0, 1e6, DIMENSIONLESS))  # UCB constant c
    pw_alpha: float = setting(0.2, PROBABILITY)
    pw_k: float = setting(4.0, positive(1000.0, DIMENSIONLESS))
    discount: float = setting(0.95, Range(0.0, 1.0, low_open=True, unit=DIMENSIONLESS))  # per 0.25 s step
    period: float = setting(0.25, positive(10.0, "s"))  # between decisions


@dataclass(frozen=True)
class DriverModelConfig:
    """Beyond the paper: how the `pomcpow` planner imagines SUMO's drivers (intersect.planner.traffic).

    Each car follows the world's IDM (`world.idm`: the planner knows SUMO's car-following values)
    along its lane behind the nearest car ahead, behind the ego's body where it lies in the car's
    lane, and, once the ego's front is past the junction's entry, short of where the ego's
    remaining path crosses the lane (the junction foe SUMO's drivers yield to) unless they would
    reach it `yield_margin` seconds after the ego left their lane; plus white noise on the
    acceleration. The keys are what the planner assumes beyond the world's IDM; the whole model,
    with the structure `intersect fit-model` searches over, is `DriverModel` (docs/pomcpow.md).
    """

    # the hardest braking the planner counts on (SUMO's drivers can brake at 9)
    max_decel: float = setting(4.5, positive(50.0, "m/s^2"))
    desired_speed: float = setting(13.88, positive(100.0, "m/s"))  # mean desired speed of a car whose own is not seen
    desired_speed_dev: float = setting(1.39, at_least(0.0, 50.0, "m/s"))  # its spread across drivers
    accel_noise: float = setting(0.3, at_least(0.0, 20.0, "m/s^2"))  # per step, white noise on each car's acceleration
    # no yielding if the driver reaches the conflict this long after the ego left
    yield_margin: float = setting(1.0, Range(-10.0, 100.0, unit="s"))


@dataclass(frozen=True)
class DriverModel:
    """The whole driver model the planner's traffic is imagined with (not a config section): the
    IDM, the keys of `DriverModelConfig`, and a structure closer to SUMO's drivers that `intersect
    fit-model` searches over (analysis/drivers.py) and the planner leaves at its defaults, each of
    which keeps the model of `DriverModelConfig` (docs/pomcpow.md: it predicts better and plans
    worse). `of` is the planner's model for a config."""

    accel: float = setting(2.6, positive(20.0, "m/s^2"))  # IDM maximum acceleration
    decel: float = setting(4.5, positive(20.0, "m/s^2"))  # IDM comfortable deceleration
    tau: float = setting(1.0, positive(10.0, "s"))  # desired time headway
    min_gap: float = setting(2.5, at_least(0.0, 50.0, "m"))  # standstill gap
    delta: float = setting(4.0, positive(20.0, DIMENSIONLESS))  # free-road exponent
    max_decel: float = setting(4.5, positive(50.0, "m/s^2"))
    desired_speed: float = setting(13.88, positive(100.0, "m/s"))
    desired_speed_dev: float = setting(1.39, at_least(0.0, 50.0, "m/s"))
    accel_noise: float = setting(0.3, at_least(0.0, 20.0, "m/s^2"))
    # drivers stop this much nearer than IDM's min_gap short of the conflict
    conflict_offset: float = setting(0.0, Range(-50.0, 50.0, unit="m"))
    yield_margin: float = setting(1.0, Range(-10.0, 100.0, unit="s"))
    # no driver wants to go faster (SUMO: its vType's maxSpeed); 0: no cap
    desired_cap: float = setting(0.0, at_least(0.0, 100.0, "m/s"))
    # A cruising car's desired speed: its own ("own"), or, behind a leader, the one at which IDM
    # keeps it cruising at that gap ("equilibrium": a follower held back by its leader wants more).
    cruise_desired: Literal["own", "equilibrium"] = "own"
    # ("equilibrium") the desired speed of a car standing behind a leader that has moved off:
    # IDM's equilibrium ("equilibrium": at a standstill, none, so it stays), or a driver's, drawn
    # ("drawn": it waits for something else, the ego, and goes once that has gone)
    standing_desired: Literal["equilibrium", "drawn"] = "equilibrium"
    # How a driver yields to the ego on the junction: "margin", as DriverModelConfig; "follow", SUMO's
    # junction leader (traffic.junction_yield): behind the ego seen as a leader on the driver's lane,
    # as far back as the ego has yet to go to clear it (`clear_offset` less) or to merge into it
    # (`merge_offset` more); where it crosses, stopping short of it instead if that is gentler.
    yield_rule: Literal["margin", "follow"] = "margin"
    clear_offset: float = setting(0.0, Range(-50.0, 50.0, unit="m"))  # ("follow")
    merge_offset: float = setting(0.0, Range(-50.0, 50.0, unit="m"))  # ("follow")
    # A mixture of yielding ("follow"): each driver yields to the ego on the junction at all with
    # probability `yield_prob`, and then treats the conflict as N(0, yield_spread) m further on
    # (a stop with its nose further in, a quicker start behind the ego), drawn per sampled state.
    yield_prob: float = setting(1.0, PROBABILITY)
    yield_spread: float = setting(0.0, at_least(0.0, 50.0, "m"))
    # ("follow") a driver that could only stop where it yields by braking harder than this goes on
    # (SUMO: a driver past the point where it can still stop, or already on the junction); 0: none
    yield_decel_limit: float = setting(0.0, at_least(0.0, 100.0, "m/s^2"))

    @staticmethod
    def of(drivers: DriverModelConfig, idm: IDMConfig) -> DriverModel:
        """The planner's model: the world's IDM, the config's driver keys, the structure at its defaults."""
        return DriverModel(accel=idm.accel, decel=idm.decel, tau=idm.tau, min_gap=idm.min_gap, delta=idm.delta,
                           **dataclasses.asdict(drivers))


@dataclass(frozen=True)
class PomcpowConfig:
    """Beyond the paper: POMCPOW (Sunberg and Kochenderfer, ICAPS 2018) over the fitted driver model.

    Observation nodes hold weighted particle beliefs (weights: the density of the node's
    observation given each particle, with the planning noise obs_sigma_*); all actions are expanded
    (four discrete actions need no action widening), and actions that cannot differ from the
    node's state (braking at rest) share one value.
    """

    queries: int = setting(2000, at_least(1, 100_000, "queries"))
    # of `planner.period`: 5 s, so crossing is reachable from rest on both turns
    depth: int = setting(20, at_least(1, 200, "steps"))
    exploration: float = setting(30.0, at_least(0.0, 1e6, DIMENSIONLESS))  # UCB constant
    # observation widening: a new child while children <= obs_k N(h,a)^obs_alpha
    obs_k: float = setting(2.0, positive(1000.0, DIMENSIONLESS))
    obs_alpha: float = setting(0.1, PROBABILITY)
    # planning observation noise along each car's lane (weights)
    obs_sigma_p: float = setting(1.0, positive(100.0, "m"))
    # planning observation noise of each car's speed (weights)
    obs_sigma_v: float = setting(0.5, positive(100.0, "m/s"))
    # reward per m/s of speed the ego's presence takes from other drivers
    politeness: float = setting(2.0, at_least(0.0, 1e6, "per m/s"))
    # reward per second a driver brakes harder than the metrics' 1 m/s^2 for the ego
    braking_cost: float = setting(0.0, at_least(0.0, 1e6, "per s"))
    waiting_cost: float = setting(2.0, at_least(0.0, 1e6, "per s"))  # reward per second a driver stands for the ego
    # The rollout policy is the paper's TTC rule with its own threshold (s): the imagined drivers
    # react to the ego, so a rollout may go into gaps the independent CV/CA cars of `pomcp` forbid.
    rollout_threshold: float = setting(2.0, at_least(0.0, 100.0, "s"))
    # s: a courtesy rule at the stop line. Before the junction the ego accelerates only while every car
    # whose lane its path enters is at least this far away in time (traffic.time_to_path, the
    # rollout rule's TTC, on the belief's means); the search is unchanged, and so are its other
    # actions. SUMO's drivers brake for an ego that leaves the stop line 4-5 s ahead of them, harder
    # than the imagined drivers do (docs/pomcpow.md, "Decision rule"). 0: no rule.
    entry_gap: float = setting(0.0, at_least(0.0, 100.0, "s"))
    # Root actions whose Q lie within tie_margin standard errors of the best, or within
    # tie_tolerance of it (a fifth of one step's action cost), are ties: before the
    # junction the slowest of them is taken (no creeping in on flat values), inside it the fastest
    # (no stopping in other drivers' way). 0: plain argmax Q.
    tie_margin: float = setting(2.0, at_least(0.0, 100.0, "std errors"))
    tie_tolerance: float = setting(1.0, at_least(0.0, 1e6, DIMENSIONLESS))
    # Beyond the paper (docs/drivers.md): each particle's drivers are of the kind drawn from their
    # track's kind posterior (a blind driver does not yield to the ego). False: every driver yields
    # (the ablation). Without a kind posterior (an all-yielding world) it makes no difference.
    kind_belief: bool = True
    drivers: DriverModelConfig = field(default_factory=DriverModelConfig)


@dataclass(frozen=True)
class RandomConfig:
    """Uniform random actions. The paper does not give the random policy's period; at 0.1 s (the
    TTC policy's) the ego's speed is a reflected random walk with drift -1 m/s^2 whose stationary
    mean is about 0.25 m/s, so it mostly times out, as the paper's did (0.4% success)."""

    period: float = setting(0.1, positive(10.0, "s"))  # between decisions
