"""`cuae predict`: read a scene from an INTERACTION recording (file, frame, agents), call a running server, print modes.

The scene's history length and time step come from the server's GetModelInfo; the map is referenced by id when the
server loaded the recording's map (its scenario name), else sent inline from `--map FILE.osm`, else omitted.
Prints one line per mode and, last, a JSON line with every mode (world frame) for scripts.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", default="127.0.0.1:50051", help="gRPC address host:port")
    parser.add_argument("--recording", type=Path, default=None, help="INTERACTION tracks file (.csv or .csv.gz)")
    parser.add_argument("--frame", type=int, default=None, help="frame_id of the current step t0 (with --recording)")
    parser.add_argument("--autoware-json", type=Path, default=None,
                        help="instead of --recording: a JSON list of autoware_perception_msgs/TrackedObjects (oldest "
                             "first, one per model step); prints PredictedObjects as the final JSON line "
                             "(clients/autoware.py)")
    parser.add_argument("--case-id", type=int, default=None, help="case of a v1.2 file")
    parser.add_argument("--agents", default="", help="comma-separated track ids to predict (default: all vehicles)")
    parser.add_argument("--map-id", default=None, help="id of a server-side map (default: the recording's scenario)")
    parser.add_argument("--map", type=Path, default=None, help="lanelet2 .osm to send inline instead")
    parser.add_argument("--timeout-s", type=float, default=10.0)
    parser.add_argument("--tls-ca", type=Path, default=None)
    parser.add_argument("--tls-cert", type=Path, default=None)
    parser.add_argument("--tls-key", type=Path, default=None)


def build_scene(args: argparse.Namespace, info) -> tuple[object, list[str]]:
    """The proto Scene for args.recording at args.frame, shaped for the server's model (info: ModelInfo)."""
    from clients.grpc_client import scene_from_histories
    from model.data.batch import MAP_TYPES, SampleConfig
    from model.data.interaction import read_recording, scene_at

    if not args.recording.is_file():
        raise UsageError(f"--recording {args.recording}: no such file")
    try:
        rec = read_recording(args.recording)
    except ValueError as exc:
        raise UsageError(f"--recording {args.recording}: {exc}") from exc
    cfg = SampleConfig(history_frames=info.history_frames, dt_s=info.dt_s)
    try:
        agents = scene_at(rec, args.frame, cfg, args.case_id)
    except ValueError as exc:
        raise UsageError(f"--frame {args.frame} / --case-id: {exc}") from exc
    if not agents:
        raise UsageError(f"--frame {args.frame}: no agent of {args.recording.name} is observed in that window")
    targets = [t for t in args.agents.split(",") if t]
    known = {a.track_id for a in agents}
    missing = [t for t in targets if t not in known]
    if missing:
        raise UsageError(f"--agents: {missing[0]!r} is not observed at frame {args.frame} (observed: {sorted(known)})")
    map_id, polylines = args.map_id, None
    if args.map is not None:
        from model.data.lanelet2 import read_map

        lines = read_map(args.map).polylines
        polylines = [(MAP_TYPES[t], p) for p, t in zip(lines.polylines, lines.types, strict=True)]
    elif map_id is None and rec.scenario in info.map_ids:
        map_id = rec.scenario
    scene = scene_from_histories(agents, targets, dt_s=info.dt_s, map_id=map_id, polylines=polylines,
                                 frame_id="map", seq=args.frame, scene_id=f"{args.recording.name}@{args.frame}")
    return scene, targets


def autoware_scene(args: argparse.Namespace, info) -> tuple[object, list]:
    """The scene of an --autoware-json history, and the history."""
    import json

    from clients.autoware import AutowareMessageError, scene_from_tracked_objects, tracked_objects_history

    try:
        history = tracked_objects_history(json.loads(args.autoware_json.read_text()))
        return scene_from_tracked_objects(history, info.history_frames, map_id=args.map_id), history
    except OSError as exc:
        raise UsageError(f"--autoware-json {args.autoware_json}: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise UsageError(f"--autoware-json {args.autoware_json}: line {exc.lineno}: {exc.msg}") from exc
    except AutowareMessageError as exc:
        raise UsageError(f"--autoware-json {args.autoware_json}: {exc}") from exc


def run(args: argparse.Namespace) -> int:
    import grpc

    from clients.grpc_client import ClientConfig, CuaeClient

    if (args.recording is None) == (args.autoware_json is None):
        raise UsageError("give exactly one of --recording (with --frame) and --autoware-json")
    if args.recording is not None and args.frame is None:
        raise UsageError("--frame is required with --recording")

    cfg = ClientConfig(target=args.server, timeout_s=args.timeout_s, tls_ca=args.tls_ca, tls_cert=args.tls_cert,
                       tls_key=args.tls_key)
    with CuaeClient(cfg) as client:
        try:
            info = client.model_info("trajectory")
            if args.autoware_json is not None:
                scene, history = autoware_scene(args, info)
            else:
                scene, _ = build_scene(args, info)
            resp = client.predict(scene)
        except grpc.RpcError as exc:
            print(f"error: {args.server}: {exc.code().name}: {exc.details()}")
            return 1
    if args.autoware_json is not None:
        from clients.autoware import predicted_objects

        predicted = predicted_objects(resp, history[-1])
        for obj in predicted["objects"]:
            conf = ", ".join(f"{p['confidence']:.3f}" for p in obj["kinematics"]["predicted_paths"])
            print(f"  object {bytes(obj['object_id']['uuid']).hex()}: paths with confidence {conf}")
        emit_json(predicted)
        return 0
    out = []
    print(f"{resp.scene_id}: {len(resp.agents)} agents, model {resp.model.name} {resp.model.bundle_hash}, "
          f"method {resp.method}, queue {resp.timing.queue_us} us, compute {resp.timing.compute_us} us")
    for agent in resp.agents:
        for k, mode in enumerate(agent.modes):
            last = mode.points[-1]
            print(f"  agent {agent.agent_id:>6} mode {k}: p={mode.probability:.3f} "
                  f"final ({last.x_m:.2f}, {last.y_m:.2f}) m at t={last.t_s:.1f} s")
        out.append({"agent_id": agent.agent_id, "modes": [
            {"probability": m.probability, "xy_m": [[p.x_m, p.y_m] for p in m.points]} for m in agent.modes]})
    emit_json({"scene_id": resp.scene_id, "method": resp.method, "bundle_hash": resp.model.bundle_hash,
               "agents": out})
    return 0
