"""Offline replay of the daemon's tracker over a window of the demo mission (session 9's experiment harness).

Run from the repository root: .venv/bin/python docs/results/demo-flight/replay/replay.py t0=38 t1=50 lag=14 seed=0
[v=1: every frame] [diag=1: at each keyframe install, the frame aligned from the truth] [tracker='{"gain_range": [0.2, 3.0]}']
[scale=S: the camera's render scale, default the demo's] [app_file=F.npy: the keyframes' appearance vector; made by a refinement from the truth at t0 when F is missing].
Frames: the demo camera (its render scale, JPEG q90), simulated autopilot (demo emulator errors), keyframe
requests rendered at once but installed `lag` frames later (the daemon's worker lag). Starts at truth.
Prints per-frame events and a summary: raw error mean/max, fail streaks (>=3 = rule-9 gap at 15 Hz)."""
import sys, json, time, numpy as np, torch, cv2
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene import DemoScene, FRAME_US
from latitude_edge.commands.demo import PRERENDER_SCALE
from latitude_edge.sim.city import City
from latitude_edge.sim.world import flight_lighting, CITY_SEED, CITY_PRESET
from latitude_edge.sim.camera_view import render_view
from latitude_edge.tracking.aligner import GravityPrior, align
from latitude_edge.tracking.motion_model import SOURCE_ATTITUDE, SOURCE_HOLD, SOURCE_POSITION, Prediction
from latitude_edge.tracking.tracker import pose_difference
from latitude_edge.benchmark.autopilot_feed import AutopilotNoise
torch.set_num_threads(1)
a = dict(x.split("=", 1) for x in sys.argv[1:])
t0, t1 = float(a.get("t0", 40)), float(a.get("t1", 50))
lag, seed, patches = int(a.get("lag", 7)), int(a.get("seed", 0)), int(a.get("patches", 28))
scale = float(a.get("scale", PRERENDER_SCALE))  # the camera's render scale
verbose = int(a.get("v", 0))
over = json.loads(a.get("tracker", "{}"))
scene = DemoScene(patches, over)
po, tc, cam, c2w = scene.options, scene.tracker_config, scene.camera, scene.c2w
ticks = list(range(int(round(t0 * 15)), int(round(t1 * 15)) + 1))
WORK = Path(a.get("work", "/tmp/latitude-replay")); WORK.mkdir(parents=True, exist_ok=True)
cache = WORK / f"frames_{t0:g}_{t1:g}_s{scale:g}.npz"
if cache.exists():
    imgs = dict(np.load(cache))
else:
    city = City.generate(CITY_SEED, CITY_PRESET); light = flight_lighting(0)
    imgs = {}
    for k in ticks:
        im = render_view(city, cam, c2w(k), light, scale)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(im, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        imgs[str(k)] = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.savez(cache, **imgs)
truths = [c2w(k) for k in ticks]; times = [k * FRAME_US for k in ticks]
app_file = Path(a.get("app_file", str(WORK / "app_78.npy")))
if a.get("app", "fix") != "fix":
    appearance = int(a["app"])
elif app_file.exists():
    appearance = torch.from_numpy(np.load(app_file))
else:  # what the daemon's global fix would give at this frame: the refinement's appearance from the truth
    from latitude_edge.refine import refine_pose
    from latitude_edge.pipeline.global_fix import refined_appearance
    rend, _ = scene.view.renderers(scene.view.tiles_near(cam, truths[0], po.prior_uncertainty_m))
    img0 = imgs[str(ticks[0])].astype(np.float32) / 255.0
    res = refine_pose(img0, cam, truths[0], rend, po.refine)
    appearance = refined_appearance(res)
    np.save(app_file, appearance.detach().numpy())
    print("fix appearance refined; final pose err", pose_difference(res.c2w, truths[0]))
noise = AutopilotNoise(**json.loads(a.get("noise", "{}")))
ap = scene.autopilot(noise).simulate(truths, times, seed)
tracker = scene.tracker(appearance)
ap.feed(tracker.motion, 0)
tracker.start(times[0], imgs[str(ticks[0])], truths[0])
pending = None  # (install at frame index, keyframe)
errs, tilts, loose, streak, streaks, fails, ev = [], [], [], 0, [], 0, {"R": 0, "B": 0, "X": 0}
tw = time.perf_counter()
for i in range(1, len(ticks)):
    ap.feed(tracker.motion, i)
    if pending is not None and i >= pending[0]:
        tracker.set_keyframe(pending[1], times[i])
        if int(a.get("diag", 0)):
            kf = pending[1]; j = pending[2]
            pyr = tracker.pyramid(imgs[str(ticks[i])])
            r_truth = tracker._align(times[i], pyr, Prediction(times[i], truths[i], SOURCE_ATTITUDE, SOURCE_POSITION))
            print(f"   install at {ticks[i]/15:.2f}: kf pose err {pose_difference(kf.c2w, truths[j])[0]:.2f} m (req {ticks[j]/15:.2f}); align from truth -> err {pose_difference(r_truth.c2w, truths[i])[0]:.2f} rms {r_truth.rms:.3f} g {r_truth.exposure[0]:.2f}")
        pending = None
    out = tracker.track(times[i], imgs[str(ticks[i])])
    if out.keyframe_requested or (tracker.request is not None and pending is None):
        req = tracker.request
        pending = (i + lag, tracker.source(cam, req.c2w, req.guide), i)
        # the daemon's worker clears the request when it installs; keep it set until then
    e = pose_difference(out.c2w if out.ok else out.candidate_c2w, truths[i])[0]  # the accepted pose (a second view may move it)
    ep = pose_difference(out.prediction.c2w, truths[i])[0]
    tag = ("R" if out.realigned else "") + ("B" if out.bounded else "") + ("X" if out.keyframe_rejected else "")
    for c in tag: ev[c] += 1
    if out.ok:
        errs.append(e); streak = 0
        # tilt in the camera axes (small-angle rotation vectors, deg): the fit's, the autopilot's and the truth's down
        down_map = tracker.motion.r_ned_drb[2]
        fit_d, true_d, ap_d = out.candidate_c2w[:, :3].T @ down_map, truths[i][:, :3].T @ down_map, tracker.motion.gravity_camera(times[i])
        ap_d = ap_d / np.linalg.norm(ap_d)
        tilts.append(np.degrees([np.cross(ap_d, fit_d), np.cross(true_d, fit_d), np.cross(true_d, ap_d)]))
        if float(a.get("loose", 0)) > 0:  # the same frame re-aligned from the fit with a loose tilt prior and no rotation prior
            g = GravityPrior(ap_d, down_map, np.radians(float(a["loose"])), tc.covariance_inflation)
            lr = align(tracker.keyframe, tracker.pyramid(imgs[str(ticks[i])]), cam, out.candidate_c2w, tracker.exposure, tc.align, g, None,
                       tracker._height_prior(times[i], Prediction(times[i], out.candidate_c2w, SOURCE_HOLD, SOURCE_POSITION)))
            loose.append(np.degrees(np.cross(true_d, lr.c2w[:, :3].T @ down_map)).tolist() + [pose_difference(lr.c2w, truths[i])[0]])
    else:
        fails += 1; streak += 1
        if streak == 3: streaks.append(round(ticks[i] / 15, 2))
    if verbose or not out.ok or tag:
        print(f"{ticks[i]/15:7.2f} {'ok ' if out.ok else 'BAD'} err {e:.2f} pred {ep:.2f} rms {out.alignment.rms:.3f} g {out.alignment.exposure[0]:.2f} kf {pose_difference(tracker.keyframe.c2w, truths[i])[0]:.1f}m {tag} {list(out.failures)} {list(out.realign_failures)} first {list(out.first_failures)}")
errs = np.array(errs)
print(json.dumps({"window": [t0, t1], "lag": lag, "seed": seed, "over": over, "frames": len(ticks) - 1, "fails": fails,
                  "gaps3": streaks, "err_mean": round(float(errs.mean()), 3), "err_p95": round(float(np.percentile(errs, 95)), 3),
                  "err_max": round(float(errs.max()), 3), "events": ev,
                  "tilt_deg": {k: np.round(np.mean(tilts, axis=0)[j], 4).tolist() for j, k in enumerate(("fit-ap", "fit-truth", "ap-truth"))},
                  **({"loose": np.round(np.mean(loose, axis=0), 4).tolist(), "loose_std": np.round(np.std(loose, axis=0), 4).tolist()} if loose else {}),
                  "wall_s": round(time.perf_counter() - tw, 1)}))
