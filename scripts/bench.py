"""Benchmark of the retargeting solver: live step latency, batch throughput, and the same work
by the scalar reference of the egocentric maths, all measured in one run on this machine.

Run ``python -m selfcontact_retarget bench [--json] [--frames N]`` or ``python scripts/bench.py``
from a source checkout (the scalar reference lives in the tests).

The performer is the test body (tests/core/bodies.py) with exact tracker mounts; the avatar
is a 1.3 m body with 4 vertebrae (a different skeleton, so the egocentric step does real
work); the take is a smooth full-body motion with fingertip markers, and the same motion is
solved again as a mocap clip's source poses (``clip_frames_per_s``: no trackers, no
reconstruction). The take and the clip are measured alike (:func:`batch_figures`: the same
frames, avatar, solver options and warm-up, solved in turn, medians of their CPU times).
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from selfcontact_retarget.core import compiled  # noqa: E402
from selfcontact_retarget.core.geometry import transforms as tf  # noqa: E402
from selfcontact_retarget.core.model.humanoid import SIDES  # noqa: E402
from selfcontact_retarget.core.model.pose import BodyPose, world_from_local  # noqa: E402
from selfcontact_retarget.core.retarget.egocentric import decode, encode  # noqa: E402
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays  # noqa: E402
from selfcontact_retarget.core.retarget.solver import RetargetSolver  # noqa: E402


def smooth_motion(user, frames: int, rate: float = 90.0) -> BodyPose:
    """A smooth full-body motion: arms, legs, hands, feet, fingers and the pelvis turning."""
    topo = user.body.topology
    t = np.arange(frames) / rate
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (frames, len(topo.bones), 1))

    def set_rot(bone: str, axis, angle) -> None:
        quats[:, topo.bone_index[bone]] = tf.quat_wxyz_from_matrix(
            tf.axis_angle_matrix(np.asarray(axis, dtype=np.float64), angle))

    set_rot("pelvis", [0, 0, 1], 0.4 * np.sin(0.3 * t))
    for k, s in enumerate(SIDES):
        phase = k * np.pi
        set_rot(f"upperarm_{s}", [1, 0.3, 0.2], 0.6 + 0.5 * np.sin(0.9 * t + phase))
        set_rot(f"forearm_{s}", [1, 0, 0], 0.9 + 0.6 * np.sin(1.3 * t + phase))
        set_rot(f"hand_{s}", [0.2, 1, 0.1], 0.4 * np.sin(1.1 * t))
        set_rot(f"thigh_{s}", [1, 0, 0], -0.3 * np.sin(0.7 * t + phase))
        set_rot(f"shin_{s}", [1, 0, 0], 0.4 + 0.3 * np.sin(0.7 * t + phase))
        for finger in ("index", "middle", "ring", "pinky"):
            for seg in ("02", "03"):
                set_rot(f"{finger}_{seg}_{s}", [1, 0, 0], 0.6 + 0.5 * np.sin(2.0 * t))
    root = np.stack([0.1 * np.sin(0.2 * t), 0.1 * np.cos(0.2 * t), np.zeros(frames)], -1)
    root = root + user.body.skeleton.frame("pelvis")[:3, 3]
    return world_from_local(user.body.skeleton, quats, root)


def setup(frames: int) -> tuple[Any, Any, TrackerArrays]:
    from tests.core.test_solver_fixtures import avatar, avatar_profile, performer, tracker_arrays

    rng = np.random.default_rng(0)
    user, offsets = performer(rng)
    target = avatar_profile(avatar(1.3, vertebrae=4, clavicle=3).body)
    motion = smooth_motion(user, frames)
    return user, target, tracker_arrays(motion, offsets)


def _frame(data: TrackerArrays, k: int) -> TrackerArrays:
    return TrackerArrays(data.times[k:k + 1], data.poses[k:k + 1], data.pose_valid[k:k + 1],
                         data.markers[k:k + 1], data.marker_valid[k:k + 1], data.curls[k:k + 1])


def _ms(samples: list[float]) -> dict[str, float]:
    a = np.array(samples) * 1000.0
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "samples": len(a)}


def run_benchmark(frames: int = 10_000, live_steps: int = 400,
                  reference_frames: int = 3) -> dict[str, Any]:
    """Every figure, measured now. Times in milliseconds, throughputs in frames per second."""
    from tests.core import reference_egocentric as ref

    user, target, data = setup(frames)
    solver = RetargetSolver(user, target)
    # a short take is stepped through again: the live figures always have their samples
    frame_list = [_frame(data, k % frames) for k in range(live_steps + 20)]
    live = RetargetSolver(user, target)
    from selfcontact_retarget.core.retarget.live_state import LiveState

    state = LiveState()
    for piece in frame_list[:20]:  # warm up caches and lazy imports
        live._solve_arrays(piece, state)
    step_times = []
    for piece in frame_list[20:]:
        t0 = time.perf_counter()
        live._solve_arrays(piece, state)
        step_times.append(time.perf_counter() - t0)
    skin_steps = skin_step_figures(user, target, frame_list)
    # the public live entry point, TrackerFrame in (includes building the frame's arrays)
    public = []
    tracker_frames = [frame_from_arrays(data, k) for k in range(min(200, frames))]
    for fr in tracker_frames:
        t0 = time.perf_counter()
        live.step(fr)
        public.append(time.perf_counter() - t0)

    batch = batch_figures(user, target, data)

    # egocentric encode + decode only: vectorised one frame, vectorised batch, scalar reference
    ego = solver.ego
    _, details = solver.solve_with_detail(_slice(data, 0, min(frames, 512)))
    d = details[0]
    one_user, one_raw = d.user[0], d.raw[0]
    vec = []
    for _ in range(50):
        t0 = time.perf_counter()
        decode(ego, encode(ego, one_user), one_raw)
        vec.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    decode(ego, encode(ego, d.user), d.raw)
    vec_batch_fps = len(d.user.frames) / (time.perf_counter() - t0)
    names = list(ego.names)
    scalar = []
    for k in range(reference_frames):
        t0 = time.perf_counter()
        for tgt in ego.targets:
            p, support, pairs = ref.encode_target(user.body, d.user[k], tgt, names)
            ref.decode_target(target.body, d.raw[k], tgt, p, support, pairs)
        scalar.append(time.perf_counter() - t0)
    scalar_ms = float(np.median(scalar) * 1000.0)
    vec_ms = float(np.median(vec) * 1000.0)
    return {
        "machine": {"platform": platform.platform(), "processor": platform.machine(),
                    "cpus": os.cpu_count(), "python": platform.python_version(),
                    "numpy": np.__version__,
                    "numba": compiled.NUMBA_VERSION,
                    "compiled_kernels": compiled.running_compiled()},
        "live_step_ms": _ms(step_times),
        "live_step_from_tracker_frame_ms": _ms(public),
        **batch,
        "egocentric_step_ms": {"median": vec_ms},
        "egocentric_batch_frames_per_s": vec_batch_fps,
        "reference": {"egocentric_step_ms": {"median": scalar_ms,
                                             "samples": reference_frames},
                      "egocentric_frames_per_s": 1000.0 / scalar_ms},
        "speedup_over_reference": {"step": scalar_ms / vec_ms,
                                   "batch": vec_batch_fps * scalar_ms / 1000.0},
        "targets": len(ego.targets), "elements": len(ego.names),
        # uncompiled, the skin measure takes some 15 s a frame: two frames
        **skin_figures(target, d.avatar.frames[:40 if compiled.running_compiled() else 2]),
        **skin_steps,
    }


BATCH_ROUNDS = 5
"""Times the take's batch and the clip are each solved whole, in turn (:func:`batch_figures`)."""


def batch_figures(user, target, data: TrackerArrays, rounds: int = BATCH_ROUNDS
                  ) -> dict[str, Any]:
    """``batch_frames_per_s``: the take's F frames solved whole from its tracker arrays
    (``RetargetSolver.solve``: reconstruction, then the stages from the egocentric encoding
    on); ``clip_frames_per_s``: the same motion's F frames as a mocap clip's source poses
    (``RetargetSolver.solve_poses``: no trackers, no reconstruction, the spine's uniform bend
    found from the clip's bones). The two are measured alike: the same frames and times, the
    same avatar, two solvers built with the same (default) options, each warmed up on the
    first 64 frames before any timing, then solved in turn (take, clip, take, ...) ``rounds``
    times so that both see the same load. Each figure is F over the median of its solves'
    CPU times (``time.process_time``: the solver runs on one thread, so on a quiet machine
    that is its wall time, and the other processes sharing this machine's cores do not
    count); ``*_wall_frames_per_s`` the same over the wall-clock times, ``clip_over_batch``
    the ratio of the two CPU figures and ``batch_rounds_frames_per_s`` each round's."""
    frames = len(data)
    clip_poses = smooth_motion(user, frames)
    take_solver, clip_solver = RetargetSolver(user, target), RetargetSolver(user, target)
    warm = min(frames, 64)
    take_solver.solve(_slice(data, 0, warm))
    clip_solver.solve_poses(BodyPose(clip_poses.topology, clip_poses.frames[:warm],
                                     clip_poses.lengths[:warm]), data.times[:warm])
    solves = {"batch": lambda: take_solver.solve(data),
              "clip": lambda: clip_solver.solve_poses(clip_poses, data.times)}
    cpu: dict[str, list[float]] = {k: [] for k in solves}
    wall: dict[str, list[float]] = {k: [] for k in solves}
    for _ in range(rounds):
        for name, solve in solves.items():
            w0, c0 = time.perf_counter(), time.process_time()
            solve()
            cpu[name].append(time.process_time() - c0)
            wall[name].append(time.perf_counter() - w0)
    fps = {k: frames / max(float(np.median(v)), 1e-9) for k, v in cpu.items()}
    return {"batch_frames_per_s": fps["batch"], "batch_frames": frames,
            "clip_frames_per_s": fps["clip"], "clip_over_batch": fps["clip"] / fps["batch"],
            "batch_wall_frames_per_s": frames / float(np.median(wall["batch"])),
            "clip_wall_frames_per_s": frames / float(np.median(wall["clip"])),
            "batch_rounds": rounds,
            "batch_rounds_frames_per_s": {k: [frames / max(t, 1e-9) for t in v]
                                          for k, v in cpu.items()}}


def skin_step_figures(user, target, frame_list: list) -> dict[str, Any]:
    """``live_step_skin_ms`` and ``live_step_proxy_only_ms``: the live step onto the
    benchmark's avatar with its skin (:func:`bench_skin`), keeping hands and forearms out of
    it, and without (``skin=False``, the elements alone), the two stepped in turn frame by
    frame in this one run; ``live_step_skin_ratio`` the ratio of their medians."""
    import dataclasses

    from selfcontact_retarget.core.retarget.live_state import LiveState

    skinned = dataclasses.replace(target, skin=bench_skin(target.body))
    solvers = {"skin": RetargetSolver(user, skinned, skin=True),
               "proxy": RetargetSolver(user, skinned, skin=False)}
    states = {k: LiveState() for k in solvers}
    times: dict[str, list[float]] = {k: [] for k in solvers}
    for k, piece in enumerate(frame_list):
        for name, solver in solvers.items():
            t0 = time.perf_counter()
            solver._solve_arrays(piece, states[name])
            if k >= 20:  # the first frames warm up caches and lazy imports
                times[name].append(time.perf_counter() - t0)
    skin, proxy = _ms(times["skin"]), _ms(times["proxy"])
    return {"live_step_skin_ms": skin, "live_step_proxy_only_ms": proxy,
            "live_step_skin_ratio": skin["median"] / proxy["median"],
            "skin_balls": solvers["skin"]._skin_solid.ball_count}


def bench_skin(body) -> Any:
    """A skin for the benchmark's avatar, about as big as a calibrated one (6,000 vertices): a
    capsule mesh around every limb and finger capsule, one bone each, and a box trunk on the
    vertebrae."""
    from selfcontact_retarget.core.formats.avatar_skin import AvatarSkin
    from selfcontact_retarget.core.geometry.skin import Skin
    from selfcontact_retarget.core.model.skin_regions import bone_regions
    from tests.core.meshes import box, capsule

    topo = body.topology
    vertices, triangles, bones = [], [], []
    count = 0
    for c in body.capsules:
        b = topo.bone_index[c.bone]
        length = float(body.skeleton.lengths[b])
        radius = 0.5 * (c.radius_head + c.radius_tail)
        v, t = capsule(radius, length / 2, rings=5, segments=16)
        v[:, 2] += length / 2
        frame = body.skeleton.rest_frames[b]
        vertices.append(v @ frame[:3, :3].T + frame[:3, 3])
        triangles.append(t + count)
        bones.append(np.full(len(v), b))
        count += len(v)
    spine = [topo.bone_index[n] for n in topo.spine_bone_names]
    joints = body.skeleton.rest_frames[spine, :3, 3]
    half = np.array([0.15, 0.1, 0.0])
    for b, a, c in zip(spine, joints[:-1], joints[1:], strict=False):
        v, t = box(np.minimum(a, c) - half, np.maximum(a, c) + half)
        vertices.append(v)
        triangles.append(t + count)
        bones.append(np.full(len(v), b))
        count += len(v)
    rest = np.concatenate(vertices)
    influences = np.zeros((len(rest), 4), dtype=np.int64)
    influences[:, 0] = np.concatenate(bones)
    weights = np.zeros((len(rest), 4))
    weights[:, 0] = 1.0
    skin = Skin(rest, influences, weights, np.concatenate(triangles),
                bone_regions(topo)[influences[:, 0]])
    return AvatarSkin(skin, influences[:, 0], np.arange(len(rest)))


def skin_figures(target, frames: np.ndarray) -> dict[str, Any]:
    """``skin_measure_ms``: one frame of the quality report's skin measures (skinning, both
    sides' penetration and two contact gaps) on :func:`bench_skin`, over solved poses."""
    from selfcontact_retarget.core.model.skin_regions import REGION_INDEX
    from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter

    skin = bench_skin(target.body)
    topo = target.body.topology
    meter = SkinMeter(skin, topo, target.body.skeleton.rest_frames)
    contacts = [(0, topo.bone_index[f"hand_{s}"], REGION_INDEX["torso"]) for s in SIDES]
    if compiled.running_compiled():
        meter.measure_frame(meter.vertices(frames[0]), contacts)  # compile and cache
    times = []
    for f in frames:
        t0 = time.perf_counter()
        meter.measure_frame(meter.vertices(f), contacts)
        times.append(time.perf_counter() - t0)
    return {"skin_measure_ms": _ms(times), "skin_vertices": skin.skin.vertex_count}


def frame_from_arrays(data: TrackerArrays, k: int):
    from selfcontact_retarget.core.formats.frame import (
        FINGERTIP_MARKERS,
        TRACKER_ROLES,
        MarkerPoint,
        RigidPose,
        TrackerFrame,
    )

    poses = {role: RigidPose(data.poses[k, r], bool(data.pose_valid[k, r]))
             for r, role in enumerate(TRACKER_ROLES) if data.pose_valid[k, r]}
    markers = {m: MarkerPoint(data.markers[k, i], bool(data.marker_valid[k, i]))
               for i, m in enumerate(FINGERTIP_MARKERS)}
    return TrackerFrame(float(data.times[k]), poses, markers)


def _slice(data: TrackerArrays, a: int, b: int) -> TrackerArrays:
    return TrackerArrays(data.times[a:b], data.poses[a:b], data.pose_valid[a:b],
                         data.markers[a:b], data.marker_valid[a:b], data.curls[a:b])


def format_figures(f: dict[str, Any]) -> str:
    m = f["machine"]
    lines = [
        f"machine: {m['platform']} ({m['processor']}, {m['cpus']} CPUs), Python {m['python']}, "
        f"numpy {m['numpy']}, solver "
        + (f"compiled (numba {m['numba']})" if m["compiled_kernels"]
           else "uncompiled (plain Python, as without numba)"),
        f"live step: median {f['live_step_ms']['median']:.3f} ms, p99 "
        f"{f['live_step_ms']['p99']:.3f} ms (from a TrackerFrame: median "
        f"{f['live_step_from_tracker_frame_ms']['median']:.3f} ms)",
        f"batch: {f['batch_frames_per_s']:.0f} frames/s over {f['batch_frames']} frames; the "
        f"same motion as a clip's source poses {f['clip_frames_per_s']:.0f} frames/s "
        f"(x{f['clip_over_batch']:.2f}; CPU time, medians of {f['batch_rounds']} solved in turn; "
        f"wall clock {f['batch_wall_frames_per_s']:.0f} and {f['clip_wall_frames_per_s']:.0f})",
        f"egocentric encode+decode: {f['egocentric_step_ms']['median']:.3f} ms a frame, "
        f"{f['egocentric_batch_frames_per_s']:.0f} frames/s batched; scalar reference "
        f"{f['reference']['egocentric_step_ms']['median']:.1f} ms a frame "
        f"(x{f['speedup_over_reference']['step']:.0f} live, "
        f"x{f['speedup_over_reference']['batch']:.0f} batched)",
        f"skin measure: {f['skin_measure_ms']['median']:.1f} ms a frame "
        f"({f['skin_vertices']} vertices)",
        f"live step with the skin kept out: median {f['live_step_skin_ms']['median']:.3f} ms, "
        f"proxy-only {f['live_step_proxy_only_ms']['median']:.3f} ms (ratio "
        f"{f['live_step_skin_ratio']:.2f}, {f['skin_balls']} balls)",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    import json

    print(json.dumps(run_benchmark(), indent=1))
