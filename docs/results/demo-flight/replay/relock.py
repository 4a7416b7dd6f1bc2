"""Relock candidate selection (session 12's experiment): which of Tracker.relocate's grid of starts wins.

Run from the repository root after replay.py has cached the windows' frames (scale 1) and app_78.npy:
.venv/bin/python docs/results/demo-flight/replay/relock.py STRIDE SEED [MIN_M MAX_M]
Every STRIDE-th frame of the five windows: the tracker starts at the previous frame's truth, a
keyframe is rendered at a prediction MIN_M-MAX_M (default 0-1.5) metres sideways of the truth, and
the frame is aligned from every start of the relocation grid (Tracker.relocation_candidates).
Prints one line per trial (the lowest-RMS passing candidate's error against the prediction start's)
and writes every candidate to WORK/relock_rows_SEED.json (rms, error, distance from the prediction)."""
import sys, json, numpy as np, torch
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene import DemoScene, FRAME_US
from latitude_edge.tracking.tracker import horizontal_axes, pose_difference
from latitude_edge.tracking.motion_model import Prediction, SOURCE_ATTITUDE, SOURCE_POSITION
torch.set_num_threads(1)
WORK = Path("/tmp/latitude-replay")
stride = int(sys.argv[1]) if len(sys.argv) > 1 else 30
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
off_range = (float(sys.argv[3]), float(sys.argv[4])) if len(sys.argv) > 4 else (0.0, 1.5)
scene = DemoScene()
appearance = torch.from_numpy(np.load(WORK / "app_78.npy"))
rng = np.random.default_rng(seed)
rows = []
for (w0, w1) in [(38, 50), (78, 90), (98, 108), (124, 140), (144, 158)]:
    imgs = dict(np.load(WORK / f"frames_{w0}_{w1}_s1.npz"))
    for k in sorted(int(k) for k in imgs)[15::stride]:
        ticks = [k - 1, k]
        truths = [scene.c2w(j) for j in ticks]; times = [j * FRAME_US for j in ticks]
        ap = scene.autopilot().simulate(truths, times, int(rng.integers(1 << 30)))
        tr = scene.tracker(appearance)
        ap.feed(tr.motion, 0); tr.start(times[0], imgs[str(ticks[0])], truths[0]); ap.feed(tr.motion, 1)
        off_m = rng.uniform(*off_range); ang = rng.uniform(0, 2 * np.pi)
        e1, e2 = horizontal_axes(tr.motion.r_ned_drb[2])
        pred_c2w = truths[1].copy(); pred_c2w[:, 3] += off_m * (np.cos(ang) * e1 + np.sin(ang) * e2)
        pred = Prediction(times[1], pred_c2w, SOURCE_ATTITUDE, SOURCE_POSITION)
        pyr = tr.pyramid(imgs[str(ticks[1])])
        tr.set_keyframe(tr.source(scene.camera, pred_c2w, pyr))
        cands = [{"ok": ok, "rms": float(res.rms), "err": pose_difference(res.c2w, truths[1])[0],
                  "dpred": pose_difference(res.c2w, pred_c2w)[0], "start0": i == 0, "points": int(res.points)}
                 for i, (ok, res) in enumerate(tr.relocation_candidates(times[1], pyr, pred))]
        rows.append({"t": k / 15, "pred_err": off_m, "cands": cands})
        c = [x for x in cands if x["ok"]]
        best = min(c, key=lambda x: x["rms"]) if c else None
        print(f"{k/15:7.2f} pred {off_m:.2f} passing {len(c)}/{len(cands)} best err {best['err'] if best else -1:.2f} "
              f"rms {best['rms'] if best else 0:.4f}  start0 err {cands[0]['err']:.2f} ok {cands[0]['ok']} rms {cands[0]['rms']:.4f}", flush=True)
json.dump(rows, open(WORK / f"relock_rows_{seed}.json", "w"))
