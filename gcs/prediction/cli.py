"""The ``gcs`` subcommands of trajectory prediction: datagen, train, evaluate-predictors, learn."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from gcs.core.methods import NETWORKS, PREDICTORS
from gcs.core.settings import GUSTY_WIND, settings
from gcs.core.vehicle_types import VehicleConfigError, load_vehicle_types
from gcs.prediction.datagen import DITHER, WIND_LEVELS, FlightData, FlightDataError, generate
from gcs.prediction.modelfile import ModelFileError
from gcs.prediction.predictors import load_predictor
from gcs.prediction.response_network import SCHEDULE
from gcs.prediction.training import TrainingSettings, train
from gcs.vehicle.disturbance import Disturbances

TEST_SEED = 1_000_003  # evaluation flights use seeds no training command defaults to
TEST_WIND_LEVELS = (*WIND_LEVELS, 1.0)
SIMULATED_PREDICTORS = ("physics", "mass_point", *NETWORKS)  # response is learned from a vehicle's logs
HELD_OUT_HORIZONS = (0.1, 1.0, 10.0)  # s: gcs learn's test
NETWORK_CHOICE_SHARE = 0.2  # of each fitted segment's end: the flights a network's training epoch is chosen on
KEEP_SIGMAS = 2.0  # a network is kept where its gain there is this many standard errors (an epoch picked on a few
# rollouts of a short log can gain there by chance and lose at 10 s on the log's held-out end)


def _types(directory: Path | None, names: list[str]):
    known = load_vehicle_types(directory)
    missing = [n for n in names if n not in known]
    if missing:
        where = directory or ", ".join(map(str, settings().vehicle_type_dirs))
        raise VehicleConfigError(f"unknown vehicle type(s) {', '.join(missing)} in {where} "
                                 f"(have {', '.join(known)})")
    return [known[n] for n in names]


def datagen(args) -> int:
    vehicle_type, = _types(args.vehicles_dir, [args.vehicle_type])
    data = generate(vehicle_type, args.trajectories, args.duration, args.seed, Disturbances.load(args.wind),
                    tuple(args.wind_levels), args.dither)
    path = data.save(args.out)
    print(f"wrote {path}: {data.trajectories} trajectories x {data.steps} steps of {vehicle_type.name} "
          f"({data.trajectories * data.steps / 1e6:.2f} M points)")
    return 0


def train_command(args) -> int:
    data = FlightData.load(args.data)
    vehicle_type, = _types(args.vehicles_dir, [data.vehicle_type])
    training = TrainingSettings(step=args.step, window=args.window, epochs=args.epochs, batch=args.batch,
                                lr=args.lr, samples_per_epoch=args.samples_per_epoch,
                                sequences_per_epoch=args.sequences_per_epoch, patience=args.patience,
                                seed=args.seed, residual=not args.no_residual)
    model = train(args.model, data, vehicle_type, training)
    model.training["data"]["file"] = str(args.data)
    out = args.out or settings().model_output / f"{vehicle_type.name}_{args.model}.pt"
    model.save(out)
    t = model.training
    print(f"wrote {out}: {args.model} for {vehicle_type.name}, {t['parameters']} parameters, "
          f"{t['epochs_run']} epochs in {t['seconds']:.0f} s, best validation loss {t['best_validation_loss']:.3e}")
    return 0


def log_segments(paths: list[Path], step: float, sysids: list[int] | None = None) -> list:
    """The offboard segments of the logs (of these vehicles only, where given), resampled every ``step`` s.

    A log named ``PATH@2,4`` gives vehicles 2 and 4 of that log only: one airframe's calibration flown as
    vehicle 1 and its missions flown as 2 and 4 of a fleet learn it together."""
    from gcs.logs import read_log

    chosen = [_chosen(path, sysids) for path in paths]
    vehicles = [streams for path, only in chosen for streams in read_log(path) if not only or streams.sysid in only]
    for v in vehicles:
        v.warn_if_damaged()
    found = [s for streams in vehicles for s in streams.segments(step)]
    if not found:
        named = sorted({sysid for _, only in chosen for sysid in only or ()})
        which = f" of vehicle(s) {', '.join(map(str, named))}" if named else ""
        raise FlightDataError(f"no offboard segment{which} of {step * 1e3:g} ms steps in {len(paths)} log(s)")
    return found


def _chosen(path: Path, sysids: list[int] | None) -> tuple[Path, list[int] | None]:
    """A log argument, PATH or PATH@SYSID[,SYSID...], as the file and the vehicles to take from it."""
    name, at, chosen = str(path).rpartition("@")
    if at and not path.exists() and re.fullmatch(r"\d+(,\d+)*", chosen):
        return Path(name), [int(x) for x in chosen.split(",")]
    return path, sysids


def learn_command(args) -> int:
    """Fit a response model to a vehicle's logs and train a network on top of it (``--network``); test them on other
    logs (``--test``), else on each segment's held-out end, beside the point mass and the physics model of the type
    (when the type is known here)."""
    import dataclasses

    from gcs.core.progress import progress_bar
    from gcs.prediction.learned_type import learned_type, measured, write_type
    from gcs.prediction.log_evaluation import contenders, evaluate_on_logs, print_log_tables, response_contenders
    from gcs.prediction.response import fit, split
    from gcs.prediction.response_network import LearnedResponse, train_network

    train, test = ((log_segments(args.logs, args.step, args.sysid), log_segments(args.test, args.step, args.sysid))
                   if args.test else split(log_segments(args.logs, args.step, args.sysid), args.hold_out))
    prior = None if args.from_model is None else LearnedResponse.load(args.from_model)
    with progress_bar(desc=f"fitting {args.type_name}'s response", unit=" iteration") as bar:
        model = fit(train, args.type_name, lambda k, cost: (bar.update(), bar.set_postfix(cost=f"{cost:.1f}")),
                    None if prior is None else prior.model, args.window, args.fit_gains)
    out = args.out or settings().model_output / f"{args.type_name}_response.json"
    learned = LearnedResponse(model)
    if args.network != "none":
        fitting, choosing = split(train, NETWORK_CHOICE_SHARE)  # the epoch kept is chosen on flights not trained on
        start = prior.network if prior is not None and prior.network is not None \
            and prior.network.architecture == args.network else None
        stages = tuple(dataclasses.replace(s, epochs=e) for s, e in zip(SCHEDULE, args.epochs, strict=True))
        network = train_network(model, fitting, choosing, args.network, stages, start, args.seed)
        r = network.record
        verdict = (f"{r['held_out_m']:.3f} m vs {r['response_only_held_out_m']:.3f} m after {r['window_s']:g} s "
                   f"on the {r['held_out_rollouts']} rollouts its epoch was chosen on, a gain of {r['gain_m']:.3f} "
                   f"+- {r['gain_se_m']:.3f} m")
        if r["gain_m"] > KEEP_SIGMAS * r["gain_se_m"]:
            network_out = network.save(out.with_suffix(".pt"))
            learned = LearnedResponse(dataclasses.replace(model, network=network_out.name), network)
            print(f"the {args.network} network on top of the response: {verdict}")
        else:
            print(f"the {args.network} network is not clearly better than the response model ({verdict}, under "
                  f"{KEEP_SIGMAS:g} standard errors): the response model is written alone")
    known = load_vehicle_types(args.vehicles_dir)
    template_name = args.template or (args.type_name if args.type_name in known else "px4_sih_quadx")
    template, = _types(args.vehicles_dir, [template_name])
    vehicle_type = learned_type(args.type_name, template, model, train)
    baselines, _ = contenders(["mass_point", "physics"], vehicle_type, known.get(args.baseline_type), args.step)
    held_out = evaluate_on_logs(test, [*response_contenders(learned), *baselines], horizons=HELD_OUT_HORIZONS)
    learned.record["held_out"] = {name: {h: r["mae_m"] for h, r in row["horizons"].items()}
                                  for name, row in held_out.items()}
    tested = f"{len(args.test)} other log(s)" if args.test else f"the last {args.hold_out:.0%} of each segment"
    learned.record["tested_on"] = [str(p) for p in args.test] if args.test else tested
    learned.model.save(out)
    print(f"wrote {out}: {args.type_name}'s response from {model.record['seconds']:.0f} s of flight in "
          f"{len(model.record['sources'])} log(s), {model.record['rollouts']} fitting rollouts"
          + (f", and {learned.model.network}: {args.network} on top" if learned.network is not None else ""))
    type_out = args.type_out or settings().vehicle_type_dirs[0] / f"{args.type_name}.yaml"
    write_type(vehicle_type, template, measured(train), type_out)
    print(f"wrote {type_out}: vehicle type {vehicle_type.name} (airframe {vehicle_type.autostart}; what the logs do "
          f"not show: {template.name}'s)")
    print_log_tables(held_out, f"held-out rollout error (m, mean after each horizon), on {tested}:")
    return 0


def evaluate_command(args) -> int:
    from gcs.logs import is_log

    if args.data and any(is_log(_chosen(p, None)[0]) for p in args.data):
        return evaluate_logs_command(args)
    from gcs.prediction.evaluation import evaluate, plot_comparison

    types = _types(args.vehicles_dir, args.vehicle_types or ["quad_a", "quad_b"])
    results = {}
    for k, vehicle_type in enumerate(types):
        data = (FlightData.load(args.data[k]) if args.data else
                generate(vehicle_type, args.trajectories, args.duration, TEST_SEED + k, Disturbances.load(args.wind),
                         tuple(args.wind_levels), dither=0.0))
        predictors = {name: load_predictor(name, [vehicle_type], args.models_dir)
                      for name in args.predictors or SIMULATED_PREDICTORS}
        results[vehicle_type.name] = evaluate(predictors, vehicle_type, data, seed=args.seed,
                                              rollout_count=args.rollouts)
    print_tables(results)
    _write_results(args, results, plot_comparison)
    return 0


def evaluate_logs_command(args) -> int:
    """The predictors on logged flights of one vehicle type (gcs.prediction.log_evaluation)."""
    from gcs.logs import LOG_SUFFIXES, is_log
    from gcs.prediction.evaluation import plot_comparison
    from gcs.prediction.log_evaluation import contenders, evaluate_on_logs, print_log_tables

    not_logs = [str(p) for p in args.data if not is_log(_chosen(p, None)[0])]
    if not_logs:
        raise FlightDataError(f"--data mixes flight logs with other files ({', '.join(not_logs)}): give logs "
                              f"({', '.join(LOG_SUFFIXES)}) of one vehicle type, or `gcs datagen` files")
    if not args.vehicle_types or len(args.vehicle_types) != 1:
        raise VehicleConfigError("logged flights are of one vehicle type: name it, --vehicle-types TYPE")
    vehicle_type, = _types(args.vehicles_dir, args.vehicle_types)
    baseline = load_vehicle_types(args.vehicles_dir).get(args.baseline_type)
    rows, missing = contenders(args.predictors or list(PREDICTORS), vehicle_type, baseline, args.step,
                               args.models_dir)
    for line in missing:
        print(f"not compared: {line}", file=sys.stderr)
    if not rows:
        raise FlightDataError("none of the predictors can be compared on these logs (see above)")
    segments = log_segments(args.data, args.step, args.sysid)
    results = {vehicle_type.name: evaluate_on_logs(segments, rows, args.rollouts, args.seed)}
    seconds = sum(s.duration for s in segments)
    print_log_tables(results[vehicle_type.name],
                     f"\n{vehicle_type.name}: {len(segments)} offboard segment(s), {seconds:.0f} s of flight in "
                     f"{len(args.data)} log(s). Table 4: mean error (m) after each horizon; Table 5: mean and largest "
                     "error (m) along the 10 s rollouts")
    _write_results(args, results, plot_comparison)
    return 0


def _write_results(args, results: dict, plot) -> None:
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        plot(results, args.plot)
        print(f"wrote {args.plot}")


def print_tables(results: dict) -> None:
    from gcs.prediction.evaluation import HORIZONS

    for vtype, rows in results.items():
        levels = list(next(iter(rows.values()))["closed_loop"]["mae_by_wind_level_m"])
        print(f"\n{vtype}: Table 3 (normalised one-step MSE), Table 4 (normalised k-step MAE), "
              f"Table 5 (10 s closed-loop MAE, m) overall and per wind level")
        print(f"{'predictor':<16} {'T3 MSE':>9} " + " ".join(f"{f'T4 {k}':>9}" for k in HORIZONS)
              + f" {'T5 MAE':>7} " + " ".join(f"{f'w={lv}':>7}" for lv in levels) + f" {'max':>6}")
        for name, r in rows.items():
            steps = r.get("steps")
            t34 = (f"{steps[1]['mse_normalised']:>9.2e} " + " ".join(f"{steps[k]['mae_normalised']:>9.2e}"
                                                                      for k in HORIZONS)) if steps else \
                f"{'-':>9} " + " ".join(f"{'-':>9}" for _ in HORIZONS)
            cl = r["closed_loop"]
            print(f"{name:<16} {t34} {cl['mae_m']:>7.3f} "
                  + " ".join(f"{cl['mae_by_wind_level_m'][lv]:>7.3f}" for lv in levels) + f" {cl['max_error_m']:>6.2f}")


def add_commands(sub) -> None:
    p = sub.add_parser("datagen", help="fly simulated training/test data for one vehicle type",
                       description="Closed-loop flights of one vehicle type along planner-like references, "
                       "in seeded wind, recorded at 1 kHz into an .npz file.")
    p.add_argument("--vehicle-type", required=True, help="type name, a file in --vehicles-dir")
    p.add_argument("--trajectories", type=int, default=50, help="flights (default: %(default)s, the paper's)")
    p.add_argument("--duration", type=float, default=40.0, help="s per flight (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wind", type=Path, default=GUSTY_WIND, help="disturbance file (default: %(default)s)")
    p.add_argument("--wind-levels", type=float, nargs="+", default=list(WIND_LEVELS),
                   help="multiples of that wind, shared evenly among the flights (default: 0 1/3 2/3 1)")
    p.add_argument("--dither", type=float, default=DITHER, help="throttle excitation std (default: %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="output .npz (keep it under data/, git-ignored)")
    p.set_defaults(func=datagen)

    defaults = TrainingSettings()
    p = sub.add_parser("train", help="train one predictor network on flight data",
                       description="Train a predictor on `gcs datagen` data. Defaults fit a 2-core CPU; "
                       "the paper's settings are --epochs 200 --batch 64 --lr 1e-3 --samples-per-epoch 1800000.")
    p.add_argument("--model", required=True, choices=NETWORKS)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, help="model file (default: <type>_<model>.pt in the first model folder)")
    for name, kind in (("step", float), ("window", int), ("epochs", int), ("batch", int), ("lr", float),
                       ("samples-per-epoch", int), ("sequences-per-epoch", int), ("patience", int), ("seed", int)):
        p.add_argument(f"--{name}", type=kind, default=getattr(defaults, name.replace("-", "_")),
                       help="(default: %(default)s)")
    p.add_argument("--no-residual", action="store_true",
                   help="predict the whole state change, as the paper does, not the nominal model's residual")
    p.set_defaults(func=train_command)

    p = sub.add_parser("evaluate-predictors", help="the paper's Tables 3-5 on held-out flights, simulated or logged",
                       description="Compare predictors on held-out flights: generated with unseen seeds (one-step "
                       "MSE, multi-step error and 10 s closed-loop MAE), or the flight logs (.ulg, .tlog) of one "
                       "vehicle type given with --data (the error after 0.1-10 s and along 10 s rollouts).")
    p.add_argument("--vehicle-types", nargs="+", help="(default: quad_a quad_b; with logs: the one type they are of)")
    p.add_argument("--predictors", nargs="+", choices=PREDICTORS,
                   help="(default: all; on simulated flights all but response, which is learned from logs)")
    p.add_argument("--data", type=Path, nargs="+", help="test data: `gcs datagen` files, one per vehicle type in the "
                   "same order, or flight logs (.ulg, .tlog, .tlog.gz) of one type")
    p.add_argument("--trajectories", type=int, default=16, help="generated test flights per type")
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--wind", type=Path, default=GUSTY_WIND)
    p.add_argument("--wind-levels", type=float, nargs="+", default=list(TEST_WIND_LEVELS),
                   help="wind multiples of the generated test flights (default: the training levels and full gusty)")
    p.add_argument("--rollouts", type=int, default=64, help="10 s rollouts per type for Table 5 (on logs: at most "
                   "this many per horizon, seeded)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start points")
    p.add_argument("--models-dir", type=Path, help="default: the settings' model folders")
    p.add_argument("--json", type=Path)
    p.add_argument("--plot", type=Path)
    p.add_argument("--sysid", type=int, nargs="+", help="with logs: these vehicles of the logs only (default: all)")
    p.add_argument("--step", type=float, default=0.01, help="with logs: s between resampled points (default: "
                   "%(default)s, the planner's predictors')")
    p.add_argument("--baseline-type", default="quad_a", help="with logs: the type whose physics model (and networks, "
                   "where the logged type has none) is compared (default: %(default)s)")
    p.set_defaults(func=evaluate_command)
    p = sub.add_parser("learn", help="learn a vehicle's closed-loop response from its flight logs (.ulg, .tlog)",
                       description="Fit the response model (gcs.prediction.response: PX4's controller shape, numbers "
                       "learned) to the OFFBOARD flying in the logs and train a network on top of it (the streaming "
                       "CNN-LSTM by default: what the model misses), testing both on each segment's held-out end "
                       "beside the point mass and the physics model. Writes <type>_response.json with its record, "
                       "<type>_response.pt (the network) and the vehicle type <type>.yaml (the logs' airframe, drag "
                       "and limits; the rest from --template).")
    p.add_argument("logs", nargs="+", type=Path)
    p.add_argument("--type", required=True, dest="type_name", help="the vehicle type the model is for")
    p.add_argument("--out", type=Path, help="model file (default: <type>_response.json in the first model folder)")
    p.add_argument("--from", type=Path, dest="from_model", metavar="MODEL",
                   help="fine-tune this response model (its own flights kept in the fit, to second order)")
    p.add_argument("--step", type=float, default=0.01, help="s (default: %(default)s, the planner's predictors')")
    p.add_argument("--test", type=Path, nargs="+", help="logs of other flights to test on (then every logged "
                   "segment is fitted)")
    p.add_argument("--hold-out", type=float, default=0.25,
                   help="without --test: the share of each segment's end kept out of the fit to test on "
                   "(default: %(default)s)")
    p.add_argument("--window", type=float, default=2.0, help="s of each fitting rollout (default: %(default)s; 8 for "
                   "a calibration flight, whose vehicle tracks well: longer rollouts show its position loop)")
    p.add_argument("--sysid", type=int, nargs="+", help="learn from these vehicles of the logs only (default: all; "
                   "LOG@2,4 takes vehicles 2 and 4 of that log alone)")
    p.add_argument("--network", choices=(*NETWORKS, "none"), default="cnn_lstm_stream",
                   help="the network trained on top of the response model, kept where it clearly beats the model on "
                   "the last 20%% of the fitted flights (default: %(default)s; none: the response model alone). On 2 "
                   "cores it takes 9 minutes for 506 s of flight, 32 for 1,190 s")
    p.add_argument("--epochs", type=int, nargs=len(SCHEDULE), default=[s.epochs for s in SCHEDULE],
                   help="the network's at most, per stage of its training: on " + " then ".join(
                       f"{s.window:g} s rollouts" for s in SCHEDULE) + " (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="the network's initial weights and batches")
    p.add_argument("--fit-gains", action="store_true", help="fit the position and velocity gains even where the logs "
                   "give PX4's (MPC_XY_P, MPC_XY_VEL_P_ACC, MPC_Z_P, MPC_Z_VEL_P_ACC; by default those are used)")
    p.add_argument("--template", metavar="TYPE", help="the vehicle type whose fields the logs do not show the type "
                   "file takes (default: the type itself where it is known, else px4_sih_quadx)")
    p.add_argument("--type-out", type=Path, metavar="FILE",
                   help="vehicle-type file to write (default: <type>.yaml in the first vehicle-type folder)")
    p.add_argument("--baseline-type", default="quad_a",
                   help="the type whose physics model is compared (default: %(default)s)")
    p.set_defaults(func=learn_command)
    for p in (sub.choices["datagen"], sub.choices["train"], sub.choices["evaluate-predictors"], sub.choices["learn"]):
        p.add_argument("--vehicles-dir", type=Path, help="default: the settings' vehicle-type folders")


def run(func, args) -> int:
    try:
        return func(args)
    except (VehicleConfigError, FlightDataError, ModelFileError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2



