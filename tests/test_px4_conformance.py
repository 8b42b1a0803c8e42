"""sim_bridge against PX4: the same script (tests/px4_script.py) flown on both, compared as a ground station sees it.

PX4's side is a real PX4 SITL (SIH quadrotor, airframe 10040, stock parameters) recorded by
tests/tools/record_px4_transcripts.py into tests/px4_transcripts/ (two runs, to see how much PX4
varies by itself), so the comparison runs without a PX4 build; with ``PX4_SITL_DIR`` set, the
``px4`` test flies the script against the live build too. sim_bridge flies a ``px4_sih_quadx``
(PX4's position controller as its response) on virtual time. What is compared: every command's
ACKs (their results and how many), the mode after it, the texts (as sent, trailing tab and chunks
included; numbers that depend on the flight masked), parameter values and types, and the timings
of boot, climb, ramp, failsafe, landing and link loss within the tolerances below, each justified
by what PX4 itself showed. What still differs is listed in docs/px4.md.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from gcs.link.px4_sitl import sitl_dir
from tests.conftest import on_virtual
from tests.px4_script import Script, record_px4

TRANSCRIPTS = sorted((Path(__file__).parent / "px4_transcripts").glob("px4_run*.json"))
PX4_READY_S = 3.0  # s from SITL's first heartbeat to STANDBY and pre-arm passed (3.01 s in both recorded runs)
PX4_ONLY = re.compile(r"^\[logger\]")  # PX4's ULog file names: the simulator writes no flight logs
BOOT_S = 1.0  # s on boot times: the estimator converges later on a loaded machine (README: 4.5-7 s from start)
TIMELINES = ("first_takeoff", "second_takeoff", "third_takeoff", "offboard_loss", "datalink", "land", "rtl")
CAUSE_S = 0.4  # s on texts that follow their cause at once (failsafe, RTL, link back): PX4's 1.00-1.08 s after
# COM_OF_LOSS_T's 1 s, within a 20 Hz setpoint period and a 10 ms chunk; a live PX4's link texts may come some 0.3 s
# after the simulator's (PX4 sends what it queued while the link was down at its own pace)
TEXT_S = 1.5  # s on take-off detected: PX4's land detector calls it once the thrust is up, 0.9-1.0 s after
# NAV_TAKEOFF, before the vehicle rises; the simulator once it leaves the ground (its climb setpoint ramps up first)
# s that the land detector ("Landing detected", then the disarm) may fire before and after PX4's. PX4's waits for
# its estimator's vertical speed to settle on the ground, which took 2-11 s after touch-down over six recorded
# landings (NAV_LAND from 2.5 m: 6.4-8.0 s; RTL from 2.5 m: 8.9-16.2 s; from 7.5 m: 15.3-23.2 s) and, live on a
# loaded machine, tens of seconds for the RTL from 2.5 m; the simulator's LAND_DETECT is PX4's quick case,
# so only the order of the texts and a detector no quicker than PX4's are checked closely: no more than 2.5 s later
# than PX4's quickest (on a loaded machine PX4's offboard-loss landing can be called over a second before the
# simulator's); earlier by as much as the script's wait allows (60 s for the disarm, which comes 2 s after PX4's
# call; the simulator calls it 6.7 s into the RTL: 51 s at most)
LAND_EARLY_S, LAND_LATE_S = 52.0, 2.5
MODE_BEFORE = {"offboard_loss": "Offboard"}  # the mode each timeline starts in (the others: hold)
HOLD_S = 3.5  # s on the take-off's hand-over to hold: PX4's runs 6.0-8.0 s after the command, seen at 1 Hz; the
# simulator's 5 s (it climbs at MPC_TKO_SPEED after lift-off, SITL at about 0.8 m/s: docs/px4.md)
CLIMB_S = 0.5  # s on the 5 m climb's time to 95 %: PX4's runs 2.8-2.9 s; 10 Hz samples; no hover-thrust estimator
CLIMB_RMS = 0.3  # m between the two climbs' height traces (PX4's runs differ by 0.1 m)
LAG_M = 0.6  # m on a ramp's lag: PX4's first leg lags 1.5 m, its second 1.1 m; the simulator's 0.9 and 1.1
OVERSHOOT_M = 0.3  # m on the overshoot and the error left after the 3 s settle (PX4: 0.44-0.54, 0.35-0.42)
# m on the same against live PX4: its return leg's overshoot is 0.71 and 0.73 m in the recorded runs and up to about
# 0.3 m more live (its velocity integrator's state varies from run to run): the recorded tolerance plus that 0.3 m
OVERSHOOT_LIVE_M = 0.6


def normal(text: str) -> str:
    """A text with the numbers that depend on the flight (altitudes) masked."""
    return re.sub(r"\d+", "#", text)


def modes_after(modes: list, before: str) -> list[str]:
    """The modes a timeline went through, without the heartbeats (1 Hz) that still showed the mode it began in."""
    names = [m for m, _ in modes]
    while names and names[0] == before and len(names) > 1:
        names.pop(0)
    return names


def timed_texts(items: list, name: str, px4: bool = False) -> list[tuple[str, float | None]]:
    """(text, time) as the station shows them (the tab of an event text off: the pieces keep it, checked apart).

    ``px4``: without what PX4's land detector says while it settles, which the simulator's has no state for. Armed
    again 1.5 s after a landing, it may call "Landing detected" at NAV_TAKEOFF and "Takeoff detected" 1 s later
    (third take-off); on the ground after a NAV_LAND it may call "Takeoff detected" and "Landing detected" again
    between its first call and the disarm."""
    shown = [(normal(t).removesuffix("\t"), a) for t, a in items if not PX4_ONLY.match(t)]
    if not px4:
        return shown
    if name.endswith("takeoff"):
        up = next((k for k, (t, _) in enumerate(shown) if t == "Takeoff detected"), len(shown))
        shown = [x for k, x in enumerate(shown) if not (k < up and x[0] == "Landing detected")]
    flap = ("Landing detected", "Takeoff detected", "Landing detected")
    k = 0
    while k + 3 <= len(shown):
        if tuple(t for t, _ in shown[k:k + 3]) == flap:
            del shown[k + 1:k + 3]  # the first call stands
        else:
            k += 1
    return shown


def compare(sim: dict, px4: dict, overshoot: float = OVERSHOOT_M) -> list[str]:
    """Every difference that matters to a ground station between two transcripts, in words (``overshoot``: the
    tolerance on a ramp's overshoot and settled error)."""
    diffs = []

    def check(ok: bool, what: str, a, b):
        if not ok:
            diffs.append(f"{what}: sim_bridge {a!r}, PX4 {b!r}")

    for key in ("base_mode", "system_status", "mode", "autopilot", "type"):
        check(sim["boot"][key] == px4["boot"][key], f"boot {key}", sim["boot"][key], px4["boot"][key])
    for key in ("standby_s", "prearm_s"):
        check(abs(sim["boot"][key] - px4["boot"][key]) <= BOOT_S, f"boot {key}", sim["boot"][key], px4["boot"][key])
    # arming before the pre-arm checks pass: refused at once, told why 1.3 s later
    got, want = ([(normal(t).removesuffix("\t"), round(a)) for t, a in x["boot"]["texts"] if not PX4_ONLY.match(t)]
                 for x in (sim, px4))
    check(got == want, "boot texts (to the second)", got, want)
    # PX4 may show a few more flags for a moment (17, stabilised, in OFFBOARD just after a failsafe landing)
    check(all(set(f) <= set(px4["base_modes"].get(m, [])) for m, f in sim["base_modes"].items()), "base_mode by mode",
          sim["base_modes"], px4["base_modes"])
    for name, p in px4["steps"].items():
        s = sim["steps"].get(name)
        if s is None:
            diffs.append(f"step {name}: not flown")
            continue
        check(s["acks"] == p["acks"], f"{name} ACKs", s["acks"], p["acks"])
        if "mode" in p:
            check(s["mode"] == p["mode"], f"{name} mode after", s["mode"], p["mode"])
        # take-off detected comes 0.9-1.0 s after NAV_TAKEOFF, at the edge of the answer window: timed below
        got, want = ([t for t, _ in timed_texts([(t, None) for t in x["texts"]], name, px4=x is p)
                      if t != "Takeoff detected"] for x in (s, p))
        check(got == want, f"{name} texts", got, want)
    check(sim["params"] == px4["params"], "parameters", sim["params"], px4["params"])
    check(sim["unknown_param"] == px4["unknown_param"], "unknown parameter", sim["unknown_param"], px4["unknown_param"])
    long_sim = [normal(c[0]) for c in sim["chunks"] if c[2] or len(c[0]) == 50]
    long_px4 = [normal(c[0]) for c in px4["chunks"] if c[2] or len(c[0]) == 50]
    check(long_sim == long_px4, "texts in pieces", long_sim, long_px4)
    # PX4 numbers its texts from 0, so all but its first have an id; the simulator gives every text one
    check(all(c[1] for c in sim["chunks"][1:]), "every text has an id", sim["chunks"][:3], px4["chunks"][:3])
    # the OFFBOARD climb and the out-and-back ramp: PX4's position controller's softness
    sc, pc = sim["climb"], px4["climb"]
    check(abs(sc["s_to_95pct"] - pc["s_to_95pct"]) <= CLIMB_S, "climb time to 95 %", sc["s_to_95pct"],
          pc["s_to_95pct"])
    n = min(len(sc["z"]), len(pc["z"]))
    rms = float(np.sqrt(np.mean((np.array(sc["z"][:n]) - np.array(pc["z"][:n])) ** 2)))
    check(rms <= CLIMB_RMS, "climb trace RMS difference (m)", round(rms, 2), 0.0)
    for k, (sl, pl) in enumerate(zip(sim["legs"], px4["legs"], strict=True)):
        check(abs(sl["lag_mean_m"] - pl["lag_mean_m"]) <= LAG_M, f"leg {k} lag", sl["lag_mean_m"], pl["lag_mean_m"])
        for key in ("overshoot_m", "error_end_m"):
            check(abs(sl[key] - pl[key]) <= overshoot, f"leg {k} {key}", sl[key], pl[key])
    # timelines: the texts in order, each at about PX4's time; the modes in order
    for name in TIMELINES:
        s, p = sim[name], px4[name]
        timed = timed_texts(s["texts"], name), timed_texts(p["texts"], name, px4=True)
        got, want = ([t for t, _ in x] for x in timed)
        check(got == want, f"{name} texts", got, want)
        if got == want:
            for (text, a), (_, b) in zip(*timed, strict=True):
                if text.startswith(("Landing detected", "Disarmed by landing")):
                    close = -LAND_EARLY_S <= a - b <= LAND_LATE_S
                elif text.startswith("Takeoff detected"):
                    close = abs(a - b) <= TEXT_S
                else:
                    close = abs(a - b) <= CAUSE_S
                check(close, f"{name} time of {text!r}", a, b)
        got, want = (modes_after(x["modes"], MODE_BEFORE.get(name, "Hold")) for x in (s, p))
        check(got == want, f"{name} modes", s["modes"], p["modes"])
        if name.endswith("takeoff"):
            hold = tuple(next(t for k, (m, t) in enumerate(x["modes"]) if m == "Hold" and k and
                              x["modes"][k - 1][0] == "Takeoff") for x in (s, p))
            check(abs(hold[0] - hold[1]) <= HOLD_S, f"{name} hand-over to hold", *hold)
    return diffs


@pytest.fixture(scope="module")
def sim_transcript() -> dict:
    """The script flown on sim_bridge: one px4_sih_quadx, PX4's boot time, everything else its defaults."""
    return on_virtual(lambda _, gs: Script(gs).run(), types=("px4_sih_quadx",), prearm_delay=PX4_READY_S)


@pytest.mark.slow
@pytest.mark.parametrize("path", TRANSCRIPTS, ids=lambda p: p.stem)
def test_sim_bridge_answers_the_script_as_recorded_px4_did(sim_transcript, path):
    diffs = compare(sim_transcript, json.loads(path.read_text()))
    assert not diffs, "\n".join(diffs)


def test_the_recorded_px4_runs_agree_with_each_other_within_the_tolerances():
    """The tolerances cover PX4's own variation: each recorded run passes against the other."""
    runs = [json.loads(p.read_text()) for p in TRANSCRIPTS]
    assert len(runs) >= 2
    diffs = compare(runs[0], runs[1])
    assert not diffs, "\n".join(diffs)


@pytest.mark.px4
@pytest.mark.realtime
@pytest.mark.subprocess
@pytest.mark.skipif(not os.environ.get("PX4_SITL_DIR"), reason="PX4_SITL_DIR names no PX4 SITL build")
def test_sim_bridge_answers_the_script_as_live_px4_does(sim_transcript, tmp_path):
    live = record_px4(sitl_dir(), tmp_path)
    (tmp_path / "px4_live.json").write_text(json.dumps(live, indent=1))
    diffs = compare(sim_transcript, live, overshoot=OVERSHOOT_LIVE_M)
    assert not diffs, "\n".join(diffs)


def test_what_px4s_land_detector_says_while_it_settles_is_its_own_but_not_the_simulators():
    """The texts PX4's land detector may add at a take-off or on the ground are tolerated from PX4; a landing called
    after the take-off, or the same texts from the simulator, are differences."""
    run = json.loads(TRANSCRIPTS[0].read_text())
    settling = json.loads(json.dumps(run))
    settling["third_takeoff"]["texts"].insert(1, ["Landing detected\t", 0.05])
    settling["steps"]["third_takeoff"]["texts"].insert(1, "Landing detected\t")
    assert not compare(run, settling)
    late = json.loads(json.dumps(run))
    late["third_takeoff"]["texts"].append(["Landing detected\t", 3.0])
    assert [d for d in compare(run, late) if d.startswith("third_takeoff texts")]
    # on the ground after NAV_LAND, PX4's detector may flap once; the same from the simulator is a difference
    flapping = json.loads(json.dumps(run))
    flapping["land"]["texts"][2:2] = [["Takeoff detected\t", 7.6], ["Landing detected\t", 8.1]]
    assert not compare(run, flapping)
    assert [d for d in compare(flapping, run) if d.startswith("land texts")]
