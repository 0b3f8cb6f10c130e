"""The staged response (UN R131): the lead's track, the required deceleration, warning before
partial before full braking, and no braking for noise (pure cores, no ROS)."""

import math

import numpy as np
import pytest

from acc_common.config import replace
from safety_supervisor.supervisor import (Mode, Supervisor, SupervisorConfig, acc_authority,
                                          achievable_decel, nominal_gain,
                                          required_decel)
from acc_common.tracker import LeadTracker, TrackNoise

CFG = SupervisorConfig()
DT = 0.01


def test_the_track_estimates_the_leads_braking_and_ignores_its_noise():
    rng = np.random.default_rng(1)
    track = LeadTracker(TrackNoise())
    v_lead, gap, v = 25.0, 40.0, 25.0
    accel = []
    for k in range(1000):
        a = -6.0 if k >= 500 else 0.0
        v_lead = max(v_lead + DT * a, 0.0)
        gap += DT * (v_lead - v)
        track.update(DT if k else 0.0, gap + 0.15 * rng.standard_normal(),
                     v_lead + 0.05 * rng.standard_normal(), v, True)
        accel.append(track.lead_accel)
    accel = np.array(accel)
    # differencing 0.05 m/s of noise at 100 Hz gives 5 m/s^2 of "braking"; the track < 1.5
    assert np.max(np.abs(accel[100:500])) < 1.5 and np.std(accel[100:500]) < 0.5
    assert accel[530] < -4.5 and abs(accel[600] + 6.0) < 0.5  # braking seen within 0.3 s


def drive_track(n, lead_accel, freeze=None, range_noise=0.25, rate_noise=0.1, rate_bias=0.0,
                seed=3, noise=TrackNoise(), freeze_range=None, stale=None):
    """A track behind a lead at ``lead_accel(k)`` (the ego at 25 m/s); the measured lead
    speed repeats its last value over the samples ``freeze`` (a stale range rate), the
    measured gap over ``freeze_range``.  Returns the track's fault flag (``doubtful``) and its
    speed error per sample (and the stale flags of both channels into ``stale``, a list)."""
    rng = np.random.default_rng(seed)
    track = LeadTracker(noise)
    v_lead, gap, v = 25.0, 45.0, 25.0
    flags, errors, held, held_gap = [], [], None, None
    for k in range(n):
        v_lead = max(v_lead + DT * lead_accel(k), 0.0)
        gap += DT * (v_lead - v)
        measured = v_lead + rate_bias + rate_noise * rng.standard_normal()
        if freeze is not None and k in freeze:
            held = measured if held is None else held
            measured = held
        measured_gap = gap + range_noise * rng.standard_normal()
        if freeze_range is not None and k in freeze_range:
            held_gap = measured_gap if held_gap is None else held_gap
            measured_gap = held_gap
        track.update(DT if k else 0.0, measured_gap, measured, v, True)
        flags.append(bool(track.doubtful))
        errors.append(track.lead_speed - v_lead)
        if stale is not None:
            stale.append((bool(track.stale_gap), bool(track.stale_speed),
                          bool(track.new_target)))
    return np.array(flags), np.array(errors)


def test_a_range_rate_frozen_as_the_lead_brakes_is_caught_by_the_range_against_it():
    """The stale sensor of issue 21, with the repeat check off (a radar that quantises its
    output): the lead brakes at 7 m/s^2 and its range rate repeats its last value for 1.5 s.
    Believed, the frozen rate is 10 m/s off at the end; the range against the range rate
    catches it within 0.7 s (0.62 s), and the track follows the range from then on."""
    brake = lambda k: -7.0 if k >= 500 else 0.0  # noqa: E731
    flags, errors = drive_track(900, brake, freeze=range(500, 650),
                                noise=TrackNoise(stale_repeats=0))
    assert not flags[:500].any(), 'no fault before the freeze'
    caught = int(np.argmax(flags[500:]))
    assert flags[500:].any() and caught * DT <= 0.7
    assert abs(errors[640]) < 2.0  # believed, the frozen rate is 10 m/s off there


def test_a_repeated_range_rate_is_not_taken_from_its_first_repeat():
    """The same freeze with the repeat check on (the default): the range rate's first repeat
    (10 ms in) is not taken, the range carries the track through the lead's braking (never
    more than 1.5 m/s off, where the frozen rate is 10 m/s off), and the rate's return is
    neither a new target nor a fault of the track (the disagreement is the stale channel's,
    which was not taken)."""
    brake = lambda k: -7.0 if k >= 500 else 0.0  # noqa: E731
    stale: list = []
    flags, errors = drive_track(900, brake, freeze=range(500, 650), stale=stale)
    speed_stale = np.array([s[1] for s in stale])
    assert not speed_stale[:501].any() and speed_stale[501:650].all()
    assert not speed_stale[651:].any()
    assert np.max(np.abs(errors[500:900])) < 1.5
    assert not flags.any() and not any(s[2] for s in stale[1:])


def test_a_repeated_range_is_not_taken_and_the_range_rate_carries_the_track():
    """The range repeats its last value for 1.5 s while the lead brakes at 7 m/s^2: the range
    rate alone carries the track (the speed error stays within 0.5 m/s), and the range's
    return 10 m later is not a new target."""
    brake = lambda k: -7.0 if k >= 500 else 0.0  # noqa: E731
    stale: list = []
    flags, errors = drive_track(900, brake, freeze_range=range(500, 650), stale=stale)
    gap_stale = np.array([s[0] for s in stale])
    assert gap_stale[501:650].all() and not gap_stale[651:].any()
    assert np.max(np.abs(errors[500:900])) < 0.5
    assert not flags.any() and not any(s[2] for s in stale[1:])


def test_a_noise_free_steady_lead_repeats_its_range_rate_and_the_range_tells_the_same():
    """Without noise a lead at a steady speed repeats its range rate: not taken, and the
    range alone keeps the track on the truth (a noise-free simulation loses nothing)."""
    stale: list = []
    flags, errors = drive_track(1000, lambda k: 0.0, range_noise=0.0, rate_noise=0.0,
                                stale=stale)
    assert all(s[1] for s in stale[2:]) and not flags.any()
    assert np.max(np.abs(errors)) < 1e-9


@pytest.mark.parametrize('bias', [0.0, 0.2])
def test_noise_and_manoeuvres_alone_raise_no_signal_fault(bias):
    """200 s of a lead that speeds up and slows down by up to 2 m/s^2, with the radar noise
    the track states (0.25 m, 0.1 m/s), and with a range rate biased by 0.2 m/s: never a
    fault."""
    weave = lambda k: 2.0 * math.sin(2 * math.pi * k * DT / 7.0)  # noqa: E731
    flags, _ = drive_track(20_000, weave, rate_bias=bias, seed=4)
    assert not flags.any()


def test_a_batch_of_tracks_is_each_track_bit_for_bit():
    rng = np.random.default_rng(2)
    gaps, speeds = rng.uniform(10, 80, (200, 3)), rng.uniform(0, 30, (200, 3))
    batch = LeadTracker(TrackNoise(), (3,))
    singles = [LeadTracker(TrackNoise()) for _ in range(3)]
    for k in range(200):
        valid = np.array([True, k % 7 != 0, k > 50])
        batch.update(DT if k else 0.0, gaps[k], speeds[k], 20.0, valid)
        for i, single in enumerate(singles):
            single.update(DT if k else 0.0, float(gaps[k, i]), float(speeds[k, i]), 20.0,
                          bool(valid[i]))
    for i, single in enumerate(singles):
        assert (batch.lead_accel[i], batch.lead_speed[i], batch.gap[i]) == (
            single.lead_accel, single.lead_speed, single.gap)


@pytest.mark.parametrize('gap, v, v_lead, decel, expected', [
    (50.0, 20.0, 0.0, 0.0, 400.0 / (2 * 48.0)),      # a stopped lead: v^2 / (2 s)
    (50.0, 25.0, 15.0, 0.0, 100.0 / (2 * 48.0)),     # a slower lead: (v - v_L)^2 / (2 s)
    (50.0, 20.0, 20.0, 0.0, 0.0),                    # nothing closing
    (30.0, 20.0, 20.0, 6.0, 400.0 / (2 * (28.0 + 400.0 / 12.0))),  # the lead stops first
    (1.0, 20.0, 20.0, 0.0, math.inf),                # already within the gap kept
])
def test_the_required_deceleration_has_its_closed_forms(gap, v, v_lead, decel, expected):
    assert required_decel(gap, v, v_lead, decel, 2.0, 0.0) == pytest.approx(expected)


def test_the_dead_time_costs_the_gap_closed_meanwhile():
    without = required_decel(50.0, 20.0, 0.0, 0.0, 2.0, 0.0)
    with_delay = required_decel(50.0, 20.0, 0.0, 0.0, 2.0, 0.5)
    assert with_delay == pytest.approx(400.0 / (2 * (48.0 - 10.0))) and with_delay > without
    assert acc_authority(CFG, 25.0) == 3.5 and acc_authority(CFG, 2.0) == 5.0


def drive(sup, samples, gap0, v0, lead_v0, lead_decel, noise=0.0, seed=0):
    """A point-mass ego that does what the supervisor commands (no road load), behind a lead
    that brakes at ``lead_decel`` from the start; returns the decisions."""
    rng = np.random.default_rng(seed)
    gap, v, v_lead, out = gap0, v0, lead_v0, []
    accel = 0.0
    for k in range(samples):
        d = sup.step(DT if k else 0.0, gap, v, v_lead + noise * rng.standard_normal(), 0.0, 0.0,
                     accel_meas_mps2=accel)
        accel = d.accel_cmd_mps2
        v_lead = max(0.0, v_lead - DT * lead_decel)
        v = max(0.0, v + DT * accel)
        gap += DT * (v_lead - v)
        out.append((d, gap))
    return out


def test_the_stages_come_in_order_warning_partial_full():
    """A lead 45 m ahead brakes at 4 m/s^2 from 25 m/s: the ACC (here: nothing) is not
    enough, the supervisor warns and brakes partially, and that suffices; 20 m ahead at
    8 m/s^2 it does not, and full braking follows the warning and the partial stage."""
    def first(out, what):
        hits = [k for k, (d, _) in enumerate(out) if what(d)]
        return hits[0] if hits else None
    mild = drive(Supervisor(CFG), 800, 45.0, 25.0, 25.0, 4.0)
    assert first(mild, lambda d: d.warning) <= first(mild, lambda d: d.mode == Mode.PARTIAL)
    assert first(mild, lambda d: d.mode == Mode.OVERRIDE) is None
    assert min(gap for _, gap in mild) > CFG.gap_min_m
    hard = drive(Supervisor(CFG), 800, 20.0, 25.0, 25.0, 8.0)
    warned, full = first(hard, lambda d: d.warning), first(hard, lambda d: d.mode == Mode.OVERRIDE)
    assert warned is not None and full is not None and warned <= full
    assert first(hard, lambda d: d.takeover) <= full
    assert min(gap for _, gap in hard) > 0.0


def test_no_braking_stage_for_a_steady_lead_seen_through_noise():
    """0.05 m/s of white noise on a lead cruising at the ego's speed 30 m from it: the margin
    response braked fully at 0.05 s; the staged response does not brake at all."""
    out = drive(Supervisor(CFG), 3000, 30.0, 25.0, 25.0, 0.0, noise=0.05, seed=3)
    assert all(d.mode == Mode.NOMINAL and not d.warning for d, _ in out)
    margin = drive(Supervisor(replace(CFG, staged_response=False)), 300, 30.0, 25.0, 25.0, 0.0,
                   noise=0.05, seed=3)
    assert any(d.mode == Mode.OVERRIDE for d, _ in margin)  # what it was


def test_a_stopped_lead_at_standstill_is_no_emergency():
    out = drive(Supervisor(CFG), 200, 2.5, 0.0, 0.0, 0.0, noise=0.05)
    assert all(d.mode == Mode.NOMINAL for d, _ in out)


def test_a_range_that_stands_while_the_range_rate_says_closing_is_a_fault():
    """A frozen range (the gap stays 150 m while the lead is 10 m/s slower): from its first
    repeat the track takes the range rate alone and the margin uses the track's gap (closing
    at 10 m/s); once it has stood for ``stale_fault_s`` against the range rate, the mode is
    FAULT (a controlled deceleration) and the reason says why.  A step in the range is
    another vehicle, not a fault."""
    sup = Supervisor(CFG)
    modes = [sup.command(DT, 150.0, 20.0, 10.0, 0.0, 0.0) for _ in range(300)]
    first = next(i for i, d in enumerate(modes) if d.mode == Mode.FAULT)
    assert CFG.stale_fault_s <= first * DT <= CFG.stale_fault_s + 0.2
    assert 'range rate disagree' in modes[first].reason
    assert abs(sup.tracker.gap - (150.0 - 10.0 * 299 * DT)) < 1.0
    sup = Supervisor(CFG)
    gap, steps = 150.0, []
    for k in range(300):
        gap = (gap - 10.0 * DT) if k != 100 else 60.0  # a cut-in at 1 s
        steps.append(sup.command(DT, gap, 20.0, 10.0, 0.0, 0.0).mode)
    assert Mode.FAULT not in steps


@pytest.mark.parametrize('friction, share, expected', [
    (0.2, 0.90, Mode.PARTIAL),    # ice: the derated grip limits; partial up to 0.95 of it
    (0.2, 0.98, Mode.OVERRIDE),
    (0.9, 0.90, Mode.OVERRIDE),   # dry: the brakes' bound limits; full beyond 0.85 of it
    (0.9, 0.80, Mode.PARTIAL)])
def test_where_the_road_limits_full_braking_partial_braking_goes_nearer_it(
        friction, share, expected):
    """A stationary target needing ``share`` of the best full braking: on ice (the road's grip,
    counted at friction_use_share, limits it) partial braking goes up to partial_share_road of
    it, on a dry road (the brakes' bound limits it) up to partial_share.  Full braking on ice
    where 0.9 of the derated grip still stops in time was the friction sweep's needless
    emergency (4.2 % of its drives, 1.0 % with the road's share)."""
    cfg, v = replace(CFG, full_onset_s=0.0), 15.0  # the share, not the onset, at stake
    grip = cfg.friction_use_share * friction * cfg.gravity_mps2
    best = min(grip, cfg.brake_decel_mps2)
    a_req = share * best
    gap = cfg.gap_min_m + v * cfg.dead_time_s + v * v / (2.0 * a_req)
    sup = Supervisor(cfg)
    for k in range(10):  # closing on it at v, the last sample at ``gap``
        d = sup.command(DT, gap + (9 - k) * v * DT, v, 0.0, 0.0, 0.0, friction=friction)
    assert d.required_decel_mps2 == pytest.approx(a_req, rel=1e-3)
    assert d.mode == expected, d.reason


def test_full_braking_waits_full_onset_s_while_partial_braking_could_still_do():
    """Closing on a stationary target at 15 m/s: the required deceleration passes the
    full-braking threshold (0.85 of what full braking gives at best) and rises.  Partial
    braking (asking for what the brakes give) acts for full_onset_s first, then full braking;
    where even full braking at its best would not do, full braking comes at once."""
    cfg, v, dry = CFG, 15.0, 0.9
    best = float(achievable_decel(cfg, nominal_gain(cfg, 1.0), 0.0, dry, 1.0))
    sup = Supervisor(cfg)
    gap = cfg.gap_min_m + v * cfg.dead_time_s + v * v / (2.0 * 0.5 * best)
    modes, needed = [], []
    while not modes or modes[-1] != Mode.OVERRIDE:
        d = sup.command(DT, gap, v, 0.0, 0.0, 0.0, friction=dry)
        modes.append(d.mode)
        needed.append(d.required_decel_mps2 > cfg.partial_share * best)
        gap -= v * DT
        assert len(modes) < 1000
    first_needed = needed.index(True)
    waited = (len(modes) - 1 - first_needed) * DT
    assert cfg.full_onset_s - DT - 1e-9 <= waited <= cfg.full_onset_s + 1e-9  # its samples
    assert all(m == Mode.PARTIAL for m in modes[first_needed:-1])
    # beyond what full braking gives at best: at once
    sup = Supervisor(cfg)
    gap = cfg.gap_min_m + v * cfg.dead_time_s + v * v / (2.0 * 1.1 * best)
    d = sup.command(DT, gap, v, 0.0, 0.0, 0.0, friction=dry)
    assert d.required_decel_mps2 > best and d.mode == Mode.OVERRIDE
