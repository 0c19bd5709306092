"""`cuae demo` (= `make demo`): default bundles, the gRPC server and the REST demo, real client calls, a plot.

Steps (each one reused from ./bundles/ on later runs unless --rebuild):
 1. simulate a few minutes of traffic (model.data.simulate: intersection, roundabout, merge) -> bundles/sim/
 2. build the sample cache from it -> bundles/sim_cache/
 3. train the "tiny" trajectory variant on it (model.trajectory.train) -> bundles/trajectory/
 4. build the image bundle: CelebA when ../shared/data/celeba exists, else the packaged digits set -> bundles/image/
 5. start `cuae serve` (gRPC + metrics) and `cuae serve --rest --no-grpc` (the REST demo) as subprocesses
 6. call every RPC with the real client, call the REST API, print the predictions, write PNG plots
 7. print how to open the page, stop both servers (SIGTERM: drain, exit 0)
bundles/ is gitignored; bundles trained on licensed data (CelebA) never leave it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from cuae_cli.common import UsageError, emit_json

REPO = Path(__file__).resolve().parents[2]  # cuae_cli/commands/demo.py -> the repository root
DEFAULT_CELEBA = REPO.parent / "shared" / "data" / "celeba"
# issue 13: no recipe that fits the demo's five minutes on this CPU trains faces that show the asked attributes
# (the CPU table trains 2 x 2 h at width 1/4: benchmarks/results/celeba_table.md), so the demo says what its
# faces are.
IMAGE_NOTE = (
    "the faces come from a model trained for {seconds:.0f} s ({seen} training images seen, {epochs:.2f} epochs of "
    "{n} CelebA faces, width {width:g} of the UAE's): expect "
    "blurry average faces that need not show the asked attributes; benchmarks/results/celeba_samples.png (README, "
    "CelebA table) shows what the table's trained bundles draw"
)


def image_note(trained: dict[str, Any], n_faces: int, width: float) -> str:
    """What the demo's faces are, from the image bundle's training record (manifest `extra`): a time budget may end
    the training inside its first epoch, so the images it saw are counted, not only the finished epochs."""
    seen = trained.get("images_seen", trained.get("epochs", 0) * n_faces)  # bundles before images_seen: epochs
    return IMAGE_NOTE.format(seconds=trained.get("train_seconds", 0.0), seen=f"{seen:,}", epochs=seen / n_faces,
                             n=n_faces, width=width)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("bundles"), help="where bundles and outputs go")
    parser.add_argument("--minutes", type=float, default=1.5, help="simulated minutes per scenario")
    parser.add_argument("--stride", type=int, default=5, help="frame stride of the training samples")
    parser.add_argument("--epochs", type=int, default=3, help="epochs of the tiny trajectory model")
    parser.add_argument("--max-samples", type=int, default=2000, help="training samples (a fixed seeded subset)")
    parser.add_argument("--image-seconds", type=float, default=45.0, help="training budget of the image bundle")
    parser.add_argument("--celeba", type=Path, default=DEFAULT_CELEBA, help="CelebA root (digits when absent)")
    parser.add_argument("--image-max-samples", type=int, default=3000, help="CelebA training images used")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rest-port", type=int, default=0, help="REST demo port (0 = a free one)")
    parser.add_argument("--rebuild", action="store_true", help="rebuild every bundle")
    parser.add_argument("--keep-running", action="store_true", help="leave the servers up until Ctrl-C")


def _step(msg: str) -> float:
    print(f"[demo] {msg}", flush=True)
    return time.monotonic()


def _done(started: float, what: str) -> None:
    print(f"[demo]   {what} in {time.monotonic() - started:.1f} s", flush=True)


def build_trajectory_bundle(out: Path, args: argparse.Namespace) -> tuple[Path, Path]:
    """Simulated scenes -> cache -> tiny model; returns (bundle, simulated data root)."""
    import torch

    from model.data.batch import SampleConfig
    from model.data.cache import build_cache, open_split
    from model.data.simulate import simulate
    from model.data.split import SplitConfig
    from model.trajectory.config import get_variant
    from model.trajectory.train import TrainOptions, train

    sim, cache, bundle = out / "sim", out / "sim_cache", out / "trajectory"
    if args.rebuild:
        for p in (sim, cache, bundle, out / "runs"):
            shutil.rmtree(p, ignore_errors=True)
    if not (sim / "maps").is_dir():
        t = _step(f"simulating {args.minutes} min of traffic per scenario (highway-env) -> {sim}")
        simulate(sim, minutes=args.minutes, seed=args.seed)
        _done(t, "simulated")
    if not (cache / "manifest.json").is_file():
        t = _step(f"building the sample cache (stride {args.stride}) -> {cache}")
        manifest = build_cache(sim, cache, SampleConfig(stride=args.stride), SplitConfig(min_val_files=1, seed=0),
                               workers=min(2, os.cpu_count() or 1), progress=False)
        _done(t, f"cached {manifest.get('counts', {})}")
    if not (bundle / "manifest.json").is_file():
        t = _step("training the tiny trajectory variant on the simulated scenes")
        torch.set_num_threads(1)  # fastest on a small shared CPU (threads contend)
        opts = TrainOptions(epochs=args.epochs, max_samples=args.max_samples, device="cpu", seed=args.seed,
                            progress=False, val_samples=256,
                            data_manifest={"source": "simulated (model.data.simulate)", "seed": args.seed})
        try:
            val = open_split(cache, "val")
        except (KeyError, ValueError):  # very short simulations may leave no file for validation
            val = None
        result = train(get_variant("tiny"), open_split(cache, "train"), val, out / "runs", opts)
        shutil.copytree(result.bundle, bundle)
        _done(t, f"trained on {result.train_samples} samples ({result.samples_per_s:.0f} samples/s)")
    return bundle, sim


def _celeba_bundle(bundle: Path, args: argparse.Namespace) -> Path:
    """model.image's demo preset on the first --image-max-samples CelebA training images (decoding all 162k
    images would take far longer than the demo's budget on this CPU)."""
    from model.image.configs import get_config
    from model.image.train import fit_mixtures, load_split, train, write_bundle

    cfg = get_config("celeba_cuae_demo")
    cfg.seed, cfg.seconds_budget, cfg.data.root = args.seed, args.image_seconds, str(args.celeba)
    cfg.data.max_samples = args.image_max_samples
    train_set = load_split(cfg.data, "train", cfg.data.max_samples)
    state = train(cfg, train_set)
    xp, cxp = fit_mixtures(state.model, train_set, cfg)
    return write_bundle(bundle, state, cfg, train_set, xp, cxp)


def build_image_bundle(out: Path, args: argparse.Namespace) -> tuple[Path, str]:
    from model.image.train import build_digits_bundle

    bundle = out / "image"
    source = "celeba" if args.celeba.is_dir() else "digits"
    if args.rebuild:
        shutil.rmtree(bundle, ignore_errors=True)
    if not (bundle / "manifest.json").is_file():
        t = _step(f"building the image bundle from {source} ({args.image_seconds:.0f} s budget)")
        if source == "celeba":
            _celeba_bundle(bundle, args)
        else:
            build_digits_bundle(bundle, seconds_budget=args.image_seconds, seed=args.seed)
        _done(t, "image bundle built")
    return bundle, source


def demo_scenes(sim: Path, out: Path, count: int = 3) -> tuple[Path, list[dict[str, Any]]]:
    """A few scenes from simulated recordings (map by id), with their true futures, as JSON for the page."""
    import numpy as np

    from clients.grpc_client import scene_from_histories
    from model.data.batch import SampleConfig
    from model.data.interaction import futures, read_recording, sample_times, scene_at
    from service.convert import proto_to_json

    cfg = SampleConfig()
    items = []
    for rec_path in sorted(sim.glob("train/*/vehicle_tracks_*.csv*"))[:count]:
        rec = read_recording(rec_path)
        times = list(sample_times(rec, cfg))
        if not times:
            continue
        case, t0, tracks = times[len(times) // 2]
        agents = scene_at(rec, t0, cfg, case)
        targets = [str(rec.track_ids[i]) for i in tracks][:4]
        scene = scene_from_histories(agents, targets, dt_s=cfg.dt_s, map_id=rec.scenario, seq=t0,
                                     scene_id=f"{rec.scenario}/{rec_path.name}@{t0}")
        fut_xy, fut_yaw, fut_mask = futures(rec, np.asarray(tracks[:4]), t0, cfg)
        items.append({"title": f"{rec.scenario} frame {t0} ({len(targets)} targets)",
                      "request": proto_to_json(_predict_request(scene)),
                      "futures": {t: {"xy": fut_xy[i].tolist(), "yaw": fut_yaw[i].tolist(),
                                      "mask": fut_mask[i].tolist()} for i, t in enumerate(targets)}})
    path = out / "demo_scenes.json"
    path.write_text(json.dumps(items))
    return path, items


def _predict_request(scene):
    from cuae_proto.v1 import predictor_pb2 as pb

    return pb.PredictTrajectoriesRequest(scene=scene)


def start_server(extra: list[str], log_path: Path, timeout_s: float = 120.0) -> tuple[subprocess.Popen, dict]:
    """`python -m service ...` in a subprocess; waits for its ready line."""
    cmd = [sys.executable, "-m", "cuae_cli", "serve", *extra]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto"),
                                                         os.environ.get("PYTHONPATH", "")])}
    log = open(log_path, "w")  # noqa: SIM115 - lives as long as the server
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if msg.get("event") == "ready":
            return proc, msg
    proc.kill()
    raise RuntimeError(f"server did not become ready ({' '.join(cmd)}); see {log_path}")


def stop_server(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait()


def plot_prediction(item: dict, resp, out_png: Path) -> Path:
    """The first target's sample (agent frame) with the predicted modes, via model.viz."""
    import math

    import numpy as np
    from cuae_proto.v1 import predictor_pb2 as pb

    from model.data.batch import SampleConfig
    from model.data.features import future_features
    from model.viz.plot import render_sample
    from service.convert import proto_from_json, trajectory_request_from_proto
    from service.settings import Settings

    cfg = SampleConfig()
    msg = proto_from_json(item["request"], pb.PredictTrajectoriesRequest)
    from model.data.lanelet2 import read_map

    sim_map = Path(item["map_path"])
    maps = {sim_map.stem: read_map(sim_map).polylines}
    req = trajectory_request_from_proto(msg, cfg, maps, Settings())
    from model.data.scene import build_samples

    arrays = build_samples(req.agents, req.target_ids[:1], req.map_polylines, cfg)
    target = req.target_ids[0]
    fut = item["futures"][target]
    arrays.update(future_features(np.asarray([fut["xy"]]), np.asarray([fut["yaw"]]), np.asarray([fut["mask"]]),
                                  arrays["origin_xy"], arrays["origin_yaw"], arrays["speed"].astype(float),
                                  arrays["size"][:, 0].astype(float), cfg.dt_s))
    sample = {k: v[0] for k, v in arrays.items()}
    agent = resp.agents[0]
    ox, oy = sample["origin_xy"]
    c, s = math.cos(sample["origin_yaw"]), math.sin(sample["origin_yaw"])
    rot = np.array([[c, s], [-s, c]])  # world -> agent
    xy = np.array([[(p.x_m, p.y_m) for p in m.points] for m in agent.modes]) - (ox, oy)
    cov = np.array([[[[p.cov_xx_m2, p.cov_xy_m2], [p.cov_xy_m2, p.cov_yy_m2]] for p in m.points]
                    for m in agent.modes])
    prob = np.array([m.probability for m in agent.modes])
    return render_sample(sample, out_png, title=f"{resp.scene_id} agent {agent.agent_id} ({resp.method})",
                         pred_xy=xy @ rot.T, pred_prob=prob, pred_cov=rot @ cov @ rot.T)


def face_grid(pngs: list[bytes], out_png: Path) -> Path:
    import io

    from PIL import Image

    tiles = [Image.open(io.BytesIO(b)).convert("RGB") for b in pngs]
    grid = Image.new("RGB", (64 * len(tiles), 64), "white")
    for i, tile in enumerate(tiles):
        grid.paste(tile, (64 * i, 0))
    grid.resize((128 * len(tiles), 128), Image.Resampling.NEAREST).save(out_png)
    return out_png


def client_calls(grpc_target: str, rest_url: str, items: list[dict], out: Path) -> dict[str, Any]:
    """Real calls over both transports; prints the predictions; returns a summary."""
    from cuae_proto.v1 import predictor_pb2 as pb
    from google.protobuf import json_format

    from clients.grpc_client import ClientConfig, CuaeClient
    from clients.rest_client import RestClient
    from service.convert import proto_from_json, proto_to_json

    summary: dict[str, Any] = {}
    with CuaeClient(ClientConfig(grpc_target, timeout_s=30)) as client:
        print(f"[demo] gRPC {grpc_target}: health {client.health()}")
        info = client.model_info("trajectory")
        print(f"[demo]   trajectory model {info.model.name} {info.model.bundle_hash}: {info.latent_method}, "
              f"{info.inference}, {info.num_modes} modes, maps {list(info.map_ids)}, buckets {list(info.buckets)}")
        first = None
        for item in items:
            req = proto_from_json(item["request"], pb.PredictTrajectoriesRequest)
            resp = client.predict(req.scene)
            first = first or (item, resp)
            print(f"[demo]   Predict {resp.scene_id}: {len(resp.agents)} agents, method {resp.method}, "
                  f"queue {resp.timing.queue_us} us, compute {resp.timing.compute_us} us")
            for agent in resp.agents:
                modes = ", ".join(f"p={m.probability:.2f}->({m.points[-1].x_m:.1f},{m.points[-1].y_m:.1f})"
                                  for m in agent.modes[:3])
                print(f"[demo]     agent {agent.agent_id}: {modes}, ...")
        item, resp = first
        futs = []
        for agent_id, fut in item["futures"].items():
            states = [pb.AgentState(t_s=round((k + 1) * 0.1, 6), x_m=xy[0], y_m=xy[1], heading_rad=yaw)
                      for k, (xy, yaw, ok) in enumerate(zip(fut["xy"], fut["yaw"], fut["mask"], strict=True)) if ok]
            futs.append(pb.AgentFuture(agent_id=agent_id, states=states))
        scene = proto_from_json(item["request"], pb.PredictTrajectoriesRequest).scene
        rec = client.reconstruct(scene, futs)
        print(f"[demo]   Reconstruct: minADE {rec.mean_metrics.min_ade_m:.3f} m, minFDE "
              f"{rec.mean_metrics.min_fde_m:.3f} m, NLL {rec.mean_metrics.nll:.2f}")
        summary["reconstruct"] = json_format.MessageToDict(rec.mean_metrics, preserving_proto_field_name=True)
        streamed = list(client.predict_stream([scene] * 3))
        print(f"[demo]   PredictStream: {len(streamed)} responses on one stream")
        iinfo = client.model_info("image")
        names = [n for n in ("Smiling", "Black_Hair", "Male") if n in iinfo.attribute_names]
        images = client.sample_images(names=names, num_samples=6, seed=0)
        faces = face_grid(list(images.images_png), out / "demo_samples.png")
        print(f"[demo]   image Predict {names}: {len(images.images_png)} PNGs ({images.method}) -> {faces}")
        recon = client.reconstruct_image(images.images_png[0], names=names)
        print(f"[demo]   image Reconstruct: {len(recon.image_png)} PNG bytes")
        plot = plot_prediction(item, resp, out / "demo_prediction.png")
        print(f"[demo]   plot of the predicted modes -> {plot}")
        summary |= {"plot": str(plot), "faces": str(faces), "grpc_modes": len(resp.agents[0].modes)}
    with RestClient(rest_url) as rest:
        body = rest.predict(proto_to_json(proto_from_json(item["request"], pb.PredictTrajectoriesRequest).scene))
        same = [a["modes"] for a in body["agents"]] == [a["modes"] for a in proto_to_json(resp)["agents"]]
        print(f"[demo] REST {rest_url}: ready {rest.ready()}, Predict gives the gRPC result: {same}")
        summary["rest_matches_grpc"] = same
    return summary


def run(args: argparse.Namespace) -> int:
    started = time.monotonic()
    out = args.out if args.out.is_absolute() else REPO / args.out
    out.mkdir(parents=True, exist_ok=True)
    try:
        traj, sim = build_trajectory_bundle(out, args)
        image, source = build_image_bundle(out, args)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    scenes_path, items = demo_scenes(sim, out)
    if not items:
        raise UsageError(f"{sim}: no simulated recording holds a full window")
    maps = sorted((sim / "maps").glob("*.osm"))
    for item in items:
        item["map_path"] = str(sim / "maps" / f"{item['request']['scene']['map']['map_id']}.osm")
    common = ["--trajectory-bundle", str(traj), "--image-bundle", str(image), "--torch-threads", "1"]
    for m in maps:
        common += ["--map", str(m)]
    t = _step("starting the gRPC server and the REST demo")
    grpc_proc, grpc_ready = start_server([*common, "--grpc-port", "0", "--metrics-port", "0"], out / "grpc.log")
    rest_proc = None
    try:
        rest_proc, rest_ready = start_server([*common, "--rest", "--no-grpc", "--rest-port", str(args.rest_port),
                                              "--demo-scenes", str(scenes_path)], out / "rest.log")
        _done(t, f"gRPC on :{grpc_ready['grpc_port']} (metrics :{grpc_ready['metrics_port']}), "
                 f"REST on :{rest_ready['rest_port']}")
        rest_url = f"http://127.0.0.1:{rest_ready['rest_port']}"
        summary = client_calls(f"127.0.0.1:{grpc_ready['grpc_port']}", rest_url, items, out)
        if source == "celeba":
            from model.checkpoint import read_manifest
            from model.image.configs import get_config

            width = get_config("celeba_cuae_demo").model.net.width
            trained = read_manifest(image).get("extra", {})
            summary["image_note"] = image_note(trained, args.image_max_samples, width)
            print(f"[demo]   note on the faces: {summary['image_note']}")
        print(f"[demo] open the page: {rest_url}/  (tick attributes -> faces; pick a scene -> modes); "
              f"metrics: http://127.0.0.1:{grpc_ready['metrics_port']}/metrics")
        if args.keep_running:
            print("[demo] servers keep running; Ctrl-C stops them", flush=True)
            try:
                while True:
                    time.sleep(1)
            except KeyboardInterrupt:
                pass
        else:
            print(f"[demo] to browse it later: python -m service --rest {' '.join(common)} --demo-scenes "
                  f"{scenes_path}  then open http://127.0.0.1:8080/")
    finally:
        codes = [stop_server(p) for p in (grpc_proc, rest_proc) if p is not None]
    print(f"[demo] servers stopped (exit codes {codes}); total {time.monotonic() - started:.1f} s")
    emit_json({"trajectory_bundle": str(traj), "image_bundle": str(image), "image_source": source,
               "seconds": round(time.monotonic() - started, 1), "server_exit_codes": codes, **summary})
    return 0 if all(c == 0 for c in codes) else 1
