"""Relock candidate selection (session 12's experiment): which of Tracker.relocate's grid of starts wins.

Run from the repository root after replay.py has cached the windows' frames (scale 1) and app_78.npy:
.venv/bin/python docs/results/demo-flight/replay/relock.py STRIDE SEED [MIN_M MAX_M]
Every STRIDE-th frame of the five windows: the tracker starts at the previous frame's truth, a
keyframe is rendered at a prediction MIN_M-MAX_M (default 0-1.5) metres sideways of the truth, and
the frame is aligned from every start of the relocation grid with the relocation's priors and gate.
Prints one line per trial (the lowest-RMS passing candidate's error against the prediction start's)
and writes every candidate to WORK/relock_rows_SEED.json (rms, error, distance from the prediction)."""
import sys, json, tomllib, dataclasses, numpy as np, torch
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[4]))
from latitude_edge.config import load_config
from latitude_edge.sim.mission import mission
from latitude_edge.sim.vehicle import fly
from latitude_edge.sim.camera_publisher import camera_c2w
from latitude_edge.maps.tile_pack import TileStore
from latitude_edge.pipeline.map_view import MapView
from latitude_edge.pipeline.options import parse_options
from latitude_edge.tracking import render_keyframe, Tracker
from latitude_edge.tracking.aligner import align
from latitude_edge.tracking.tracker import pose_difference, gravity_prior
from latitude_edge.tracking.motion_model import Prediction, SOURCE_ATTITUDE, SOURCE_POSITION
from latitude_edge.benchmark.autopilot_feed import TrackAutopilot, AutopilotNoise
torch.set_num_threads(1)
assets = Path(__file__).resolve().parents[4] / "latitude_edge" / "assets" / "demo"
WORK = Path("/tmp/latitude-replay")
cfg = load_config(assets / "latitude-edge.toml")
po = parse_options(tomllib.loads((assets / "latitude-edge.toml").read_text())["localiser"]["options"], assets.resolve())
tc = dataclasses.replace(po.tracker, renew_inline=False, keyframe=dataclasses.replace(po.tracker.keyframe, patches=28))
cam = cfg.camera.to_camera(); geo = cfg.geo_reference.to_geo_reference()
traj = fly(mission("demo")); P = 66_667
def c2w(k):
    s = traj.state(k * P); return camera_c2w(s.position_ned_m, s.r_ned_body, cfg.mount, geo)
store = TileStore(po.map_dir, po.tile_cache_bytes); r = po.refine
view = MapView(store, po.max_footprint_m, po.keyframe_samples or (r.coarse_samples, r.fine_samples))
appearance = torch.from_numpy(np.load(WORK / "app_78.npy"))
def source(camera, pose, guide):
    tiles = view.tiles_near(camera, pose, tc.renew_translation_m); _, rend = view.renderers(tiles)
    return render_keyframe(rend, camera, pose, guide, appearance, tc.keyframe)
rng = np.random.default_rng(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
rows = []
windows = [(38, 50), (78, 90), (98, 108), (124, 140), (144, 158)]
for (w0, w1) in windows:
    imgs = dict(np.load(WORK / f"frames_{w0}_{w1}_s1.npz"))
    ks = sorted(int(k) for k in imgs)
    for k in ks[15::int(sys.argv[1]) if len(sys.argv) > 1 else 30]:
        ticks = [k - 1, k]
        truths = [c2w(j) for j in ticks]; times = [j * P for j in ticks]
        ap = TrackAutopilot(np.asarray(cfg.geo_reference.r_ned_drb), np.asarray(cfg.mount.r_body_camera), AutopilotNoise()).simulate(truths, times, int(rng.integers(1 << 30)))
        tr = Tracker(cam, source, tc, TrackAutopilot(np.asarray(cfg.geo_reference.r_ned_drb), np.asarray(cfg.mount.r_body_camera)).motion_model())
        ap.feed(tr.motion, 0); tr.start(times[0], imgs[str(ticks[0])], truths[0]); ap.feed(tr.motion, 1)
        off_m = rng.uniform(float(sys.argv[3]) if len(sys.argv) > 3 else 0.0, float(sys.argv[4]) if len(sys.argv) > 4 else 1.5); ang = rng.uniform(0, 2 * np.pi)
        down = tr.motion.r_ned_drb[2]; e1 = np.cross(down, [0, 0, 1.0]); e1 /= np.linalg.norm(e1); e2 = np.cross(down, e1)
        pred_c2w = truths[1].copy(); pred_c2w[:, 3] += off_m * (np.cos(ang) * e1 + np.sin(ang) * e2)
        pred = Prediction(times[1], pred_c2w, SOURCE_ATTITUDE, SOURCE_POSITION)
        pyr = tr.pyramid(imgs[str(ticks[1])])
        kf = source(cam, pred_c2w, pyr)
        tr._install(kf, None); tr._history.clear()
        grav = gravity_prior(tr.motion, tc, times[1]); height = tr._height_prior(times[1], pred)
        cands = []
        for off in tr._search_offsets():
            st = pred_c2w.copy(); st[:, 3] += off
            res = align(kf, pyr, cam, st, tr.exposure, tc.align, grav, None, height)
            ok = not tr._gate(res, tr._covariance(res), pred, tc.relocate_radius_m)
            cands.append({"ok": ok, "rms": float(res.rms), "err": pose_difference(res.c2w, truths[1])[0],
                          "dpred": pose_difference(res.c2w, pred_c2w)[0], "start0": bool(np.all(off == 0)), "points": int(res.points)})
        rows.append({"t": k / 15, "pred_err": off_m, "cands": cands})
        c = [x for x in cands if x["ok"]]
        best = min(c, key=lambda x: x["rms"]) if c else None
        print(f"{k/15:7.2f} pred {off_m:.2f} passing {len(c)}/{len(cands)} best err {best['err'] if best else -1:.2f} rms {best['rms'] if best else 0:.4f}  start0 err {cands[0]['err']:.2f} ok {cands[0]['ok']} rms {cands[0]['rms']:.4f}", flush=True)
json.dump(rows, open(WORK / f"relock_rows_{sys.argv[2] if len(sys.argv) > 2 else 0}.json", "w"))
