"""Deployment loop: sensors in, exported policy, joint targets out, at 60 Hz, with a watchdog.

* `SensorSource` gives the latest `SensorFrame`: hand joint angles (rad) and velocities (rad/s), an RGB
  frame (any size) and the 20 glove voltages (V), each stream with the time it was measured.
* `ActuatorSink` takes the 20 joint targets (actuator units, the policy's ``targets`` output).
* `DeploymentLoop` ticks at ``rate_hz``: glove voltages become bits with the calibrated 0.2 V threshold (or
  a hysteresis pair in volts), the frame is cropped to a square and resized to the policy's training size,
  the exported policy (`sim2real.export`) runs, action smoothing is applied if the run trained with it, and
  the targets are sent. **Watchdog:** when a stream the policy needs is missing, non-finite or older than
  ``max_age_s``, the loop sends the last safe target again (or nothing, before the first one) and says so
  once per stale spell; it resumes when fresh data arrive.
* `SimSource` / `SimSink` stand in for the robot with our simulator, for rehearsal: a camera pose offset,
  voltage noise, a latency of whole policy steps and dropped frames; `rehearse` runs episodes through the
  loop and reports success. A ROS 2 adapter sketch is in docs/deploy.md.

The glove calibration ``U = 0.7216 F^0.5025 + 0.0398`` (`vtdexmanip.tactile`) puts 0.2 V at 0.049 N; the
simulated policy was trained with a force threshold (0.01 N by default), so a real glove with 0.2 V reads
slightly fewer contacts than the simulation, as in the paper's deployment.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from ..tactile import force_to_voltage, voltage_to_force
from .export import ExportedPolicy

VOLTAGE_THRESHOLD = 0.2
"""The paper's binarization threshold for the real glove (appendix C.1), volts."""


@dataclass
class SensorFrame:
    joint_pos: np.ndarray | None
    joint_vel: np.ndarray | None
    joint_stamp: float
    voltages: np.ndarray | None = None
    tactile_stamp: float = float("-inf")
    rgb: np.ndarray | None = None
    image_stamp: float = float("-inf")
    episode: int = 0
    """Changes when the world was reset (simulation); the loop then clears its smoothing and hysteresis."""


class SensorSource:
    """Where the loop reads the robot's state; subclass and implement `read` (and `now` for another clock)."""

    def read(self) -> SensorFrame:  # pragma: no cover - interface
        raise NotImplementedError

    def now(self) -> float:
        """The clock of the frames' stamps (default: `time.monotonic`)."""
        return time.monotonic()


class ActuatorSink:
    """Where the loop sends joint targets; subclass and implement `send`."""

    def send(self, targets: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def hold(self) -> None:
        """Called on a watchdog hold before any target was sent: keep the robot where it is (default: nothing)."""


class VoltageBinarizer:
    """Glove voltages (n, 20) to bits: above ``threshold`` V, or hysteresis (low, high) V over time."""

    def __init__(self, threshold: float = VOLTAGE_THRESHOLD, hysteresis: tuple[float, float] | None = None,
                 pads: int = 20):
        if hysteresis is not None and not (0 <= hysteresis[0] <= hysteresis[1]):
            raise ValueError(f"voltage hysteresis needs 0 <= low <= high, got {hysteresis}")
        if not (threshold >= 0):
            raise ValueError(f"voltage threshold must be >= 0 V, got {threshold}")
        self.threshold, self.hysteresis = float(threshold), hysteresis
        self.state = np.zeros(pads, dtype=bool)

    def reset(self) -> None:
        self.state[:] = False

    def __call__(self, voltages: np.ndarray) -> np.ndarray:
        u = np.asarray(voltages, dtype=np.float64)
        if self.hysteresis is None:
            on = u > self.threshold
        else:
            low, high = self.hysteresis
            on = (u > high) | ((u > low) & self.state)
            self.state = on.copy()
        return on.astype(np.float32)

    @property
    def threshold_force(self) -> float:
        """The force (N) the voltage threshold corresponds to through the glove calibration."""
        return float(voltage_to_force(self.threshold))


def crop_resize(rgb: np.ndarray, size: int, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3): crop ``box`` (x0, y0, x1, y1) or the centred square, then resize."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"camera frame must be (H, W, 3) RGB, got shape {img.shape}")
    h, w = img.shape[:2]
    if box is None:
        s = min(h, w)
        x0, y0 = (w - s) // 2, (h - s) // 2
        box = (x0, y0, x0 + s, y0 + s)
    x0, y0, x1, y1 = box
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ValueError(f"crop box {box} does not fit a {w}x{h} frame")
    crop = img[y0:y1, x0:x1]
    if crop.shape[0] == size and crop.shape[1] == size:
        return np.ascontiguousarray(crop, dtype=np.uint8)
    x = torch.from_numpy(np.ascontiguousarray(crop)).permute(2, 0, 1)[None].float()
    x = torch.nn.functional.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


@dataclass
class LoopConfig:
    rate_hz: float = 60.0
    threshold_v: float = VOLTAGE_THRESHOLD
    hysteresis_v: tuple[float, float] | None = None
    max_age_s: float = 0.1
    """Watchdog: a stream older than this (or missing / non-finite) holds the last safe target."""
    crop: tuple[int, int, int, int] | None = None
    """(x0, y0, x1, y1) of the camera frame to feed the policy; None = the centred square."""


@dataclass
class LoopStats:
    ticks: int = 0
    sent: int = 0
    holds: int = 0
    stale_spells: int = 0
    overruns: int = 0
    messages: list[str] = field(default_factory=list)


class DeploymentLoop:
    def __init__(self, policy: ExportedPolicy | str, source: SensorSource, sink: ActuatorSink,
                 config: LoopConfig | None = None, log=print):
        self.policy = policy if isinstance(policy, ExportedPolicy) else ExportedPolicy(policy)
        self.source, self.sink = source, sink
        self.config = config or LoopConfig()
        if not (self.config.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.config.rate_hz}")
        self.log = log
        meta = self.policy.meta
        self.needs = ["joints"] + [s for s in ("tactile", "image") if s in meta["inputs"]]
        self.image_size = meta.get("image_size")
        self.ema = float(meta.get("action_ema") or 1.0)
        self.binarizer = VoltageBinarizer(self.config.threshold_v, self.config.hysteresis_v)
        self.last_targets: np.ndarray | None = None
        self.stats = LoopStats()
        self._stale = False
        self._episode = None

    def _problem(self, frame: SensorFrame, now: float) -> str | None:
        limit = self.config.max_age_s
        checks = {"joints": (frame.joint_stamp, [frame.joint_pos, frame.joint_vel]),
                  "tactile": (frame.tactile_stamp, [frame.voltages]), "image": (frame.image_stamp, [frame.rgb])}
        for name in self.needs:
            stamp, arrays = checks[name]
            if any(a is None for a in arrays):
                return f"no {name} data yet"
            if name != "image" and not all(np.isfinite(np.asarray(a, dtype=float)).all() for a in arrays):
                return f"{name} data contain NaN or inf"
            age = now - stamp
            if age > limit:
                return f"{name} data are {age:.3f} s old (limit {limit:.3f} s)"
        return None

    def step(self) -> tuple[np.ndarray | None, str | None]:
        """One tick: returns (targets sent or None, the watchdog's reason when it held)."""
        frame = self.source.read()
        now = self.source.now()
        self.stats.ticks += 1
        if frame.episode != self._episode:
            self._episode = frame.episode
            self.binarizer.reset()
            self.last_targets = None
        problem = self._problem(frame, now)
        if problem is not None:
            self.stats.holds += 1
            if not self._stale:
                self._stale = True
                self.stats.stale_spells += 1
                msg = (f"watchdog: {problem}: holding the last safe target" if self.last_targets is not None
                       else f"watchdog: {problem}: no target sent yet, holding still")
                self.stats.messages.append(msg)
                self.log(msg)
            if self.last_targets is not None:
                self.sink.send(self.last_targets)
            else:
                self.sink.hold()
            return self.last_targets, problem
        if self._stale:
            self._stale = False
            self.log("watchdog: fresh sensor data again, resuming the policy")
        feeds = {"joint_pos": np.asarray(frame.joint_pos, np.float32)[None],
                 "joint_vel": np.asarray(frame.joint_vel, np.float32)[None]}
        if "tactile" in self.needs:
            feeds["tactile"] = self.binarizer(frame.voltages)[None]
        if "image" in self.needs:
            feeds["image"] = crop_resize(frame.rgb, self.image_size, self.config.crop)[None]
        _, targets = self.policy(**feeds)
        targets = targets[0]
        if self.ema < 1.0 and self.last_targets is not None:
            targets = self.ema * targets + (1.0 - self.ema) * self.last_targets
        self.sink.send(targets)
        self.stats.sent += 1
        self.last_targets = targets
        return targets, None

    def run(self, steps: int | None = None, duration_s: float | None = None, realtime: bool = True,
            until=None) -> LoopStats:
        """Tick ``steps`` times (or for ``duration_s``, or until ``until()`` is true); paced at ``rate_hz``
        with ``realtime`` (a late tick is counted in ``stats.overruns`` and the schedule restarts from it)."""
        period = 1.0 / self.config.rate_hz
        start = next_t = time.monotonic()
        k = 0
        while (steps is None or k < steps) and (duration_s is None or time.monotonic() - start < duration_s):
            if until is not None and until():
                break
            self.step()
            k += 1
            if realtime:
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.stats.overruns += 1
                    next_t = time.monotonic()
        return self.stats


# -- rehearsal in the simulator ------------------------------------------------------------------------------

@dataclass
class SimSourceConfig:
    latency_steps: int = 1
    """Every stream arrives this many policy steps late."""
    drop_rate: float = 0.05
    """Probability that a stream's new measurement of a step is lost (the previous one stays the latest)."""
    voltage_noise: float = 0.02
    """Gaussian noise on the glove voltages (V)."""
    camera_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Camera position offset (m) from the simulated camera's pose, a miscalibrated real camera."""
    camera_tilt_deg: float = 0.0
    """Camera rotation offset about its own x axis (degrees)."""
    render_size: int | None = None
    """Side of the rendered (square) view; None = twice the policy's image size, which the loop resizes down."""
    pad_width: int = 40
    """Columns of grey added on each side, so frames are wider than tall like a real camera's and the loop's
    centred square crop is exercised."""


class SimSource(SensorSource):
    """One simulated hand and object seen through imperfect sensors; `SimSink` steps it with the targets."""

    def __init__(self, task: str, objects=None, split: str = "seen", seed: int = 0, config: SimSourceConfig | None = None,
                 camera: str | None = None, image_size: int = 112, tactile_threshold_n: float = 0.01, nthread: int = 1):
        from ..rl.env_factory import make_env

        self.config = cfg = config or SimSourceConfig()
        if cfg.latency_steps < 0 or not (0.0 <= cfg.drop_rate < 1.0) or cfg.voltage_noise < 0:
            raise ValueError(f"SimSource needs latency_steps >= 0, 0 <= drop_rate < 1 and voltage_noise >= 0, got "
                             f"{cfg.latency_steps}, {cfg.drop_rate}, {cfg.voltage_noise}")
        self.render_size = int(cfg.render_size or 2 * image_size)
        self.env = make_env(task, 1, seed, split, nthread=nthread, objects=objects, camera=camera,
                            image_size=self.render_size, tactile={"threshold": tactile_threshold_n})
        self.camera = camera
        self.rng = np.random.default_rng([seed, 0xDE9])
        if camera is not None:
            self._offset_camera()
        self.dt = self.env.policy_dt
        self.t = 0.0
        self.episode = 0
        self.results: list[dict] = []
        self._history: deque = deque(maxlen=cfg.latency_steps + 1)
        self._latest = {"joints": None, "tactile": None, "image": None}
        self.env.reset(seed=seed)
        self._measure()

    def _offset_camera(self) -> None:
        r = self.env.renderer
        cid = r.camera_id
        tilt = np.deg2rad(self.config.camera_tilt_deg)
        q = np.array([np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0])
        for m in r.models:
            m.cam_pos[cid] = m.cam_pos[cid] + np.asarray(self.config.camera_offset)
            out = np.zeros(4)
            import mujoco

            mujoco.mju_mulQuat(out, m.cam_quat[cid], q)
            m.cam_quat[cid] = out

    def now(self) -> float:
        return self.t

    def _measure(self) -> None:
        """Record what the sensors see now (delivered `latency_steps` later)."""
        env = self.env
        q = env.sim.qpos[0, env.hand_qadr].copy()
        qd = env.sim.qvel[0, env.hand_dadr].copy()
        u = force_to_voltage(env.touch_forces()[0]) + self.rng.normal(0.0, self.config.voltage_noise, 20)
        rgb = None
        if self.camera is not None:
            p = self.config.pad_width
            view = env.images()[0]
            rgb = np.full((view.shape[0], view.shape[1] + 2 * p, 3), 128, np.uint8)
            rgb[:, p:p + view.shape[1]] = view
        self._history.append({"t": self.t, "joints": (q, qd), "tactile": u, "image": rgb})

    def read(self) -> SensorFrame:
        if len(self._history) > self.config.latency_steps:
            m = self._history[0]
            for stream in ("joints", "tactile", "image"):
                if m[stream] is None:
                    continue
                if self._latest[stream] is None or self.rng.random() >= self.config.drop_rate:
                    self._latest[stream] = (m["t"], m[stream])
        j, tac, img = self._latest["joints"], self._latest["tactile"], self._latest["image"]
        return SensorFrame(joint_pos=None if j is None else j[1][0], joint_vel=None if j is None else j[1][1],
                           joint_stamp=float("-inf") if j is None else j[0],
                           voltages=None if tac is None else tac[1], tactile_stamp=float("-inf") if tac is None else tac[0],
                           rgb=None if img is None else img[1], image_stamp=float("-inf") if img is None else img[0],
                           episode=self.episode)

    def apply(self, targets: np.ndarray | None) -> None:
        """Advance the simulation one policy step toward `targets` (None: keep the current targets)."""
        env = self.env
        if targets is None:
            ctrl = env.sim.ctrl[0, env.act_ids]
        else:
            ctrl = np.asarray(targets, dtype=np.float64)
        actions = 2.0 * (ctrl - env.ctrl_lo) / (env.ctrl_hi - env.ctrl_lo) - 1.0
        _, _, _, _, info = env.step(actions[None].astype(np.float32))
        self.t += self.dt
        ep = info.get("episode")
        if ep is not None:
            self.results.append({"success": bool(ep["success"][0]), "length": int(ep["length"][0]),
                                 "object": env.objects[int(ep["object"][0])].name})
            self.episode += 1
            self._history.clear()  # the sensors see the new episode from now on (a real reset takes time too)
            self._latest = {"joints": None, "tactile": None, "image": None}
        self._measure()

    def close(self) -> None:
        self.env.close()


class SimSink(ActuatorSink):
    def __init__(self, source: SimSource):
        self.source = source

    def send(self, targets: np.ndarray) -> None:
        self.source.apply(targets)

    def hold(self) -> None:
        self.source.apply(None)


def rehearse(policy_path: str, episodes_per_object: int = 1, split: str = "seen", objects=None, seed: int = 0,
             source_config: SimSourceConfig | None = None, loop_config: LoopConfig | None = None,
             log=None) -> dict:
    """Run the deployment loop against `SimSource` on every object of a split; success and watchdog counts."""
    from ..tasks.registry import make_task

    policy = ExportedPolicy(policy_path)
    meta = policy.meta
    names = list(objects) if objects else make_task(meta["task"]).object_names(split)
    loop_config = loop_config or LoopConfig()
    out = {"policy": policy_path, "task": meta["task"], "method": meta["method"], "split": split if not objects else None,
           "episodes_per_object": episodes_per_object, "source": dict(vars(source_config or SimSourceConfig())),
           "loop": vars(loop_config).copy(), "objects": {}, "holds": 0, "stale_spells": 0, "ticks": 0}
    messages = []
    for k, name in enumerate(names):
        src = SimSource(meta["task"], objects=(name,), seed=seed + k, config=source_config,
                        camera=meta.get("camera"), image_size=meta.get("image_size") or 112,
                        tactile_threshold_n=meta.get("tactile_threshold_n", 0.01))
        loop = DeploymentLoop(policy, src, SimSink(src), loop_config, log=log or messages.append)
        loop.run(realtime=False, until=lambda: len(src.results) >= episodes_per_object)
        ok = [r["success"] for r in src.results[:episodes_per_object]]
        out["objects"][name] = {"success_rate": float(np.mean(ok)), "episodes": len(ok)}
        out["holds"] += loop.stats.holds
        out["stale_spells"] += loop.stats.stale_spells
        out["ticks"] += loop.stats.ticks
        src.close()
    total = [o["success_rate"] * o["episodes"] for o in out["objects"].values()]
    n = sum(o["episodes"] for o in out["objects"].values())
    out["success_rate"] = float(sum(total) / n)
    out["episodes"] = n
    out["watchdog_messages"] = messages[:20]
    return out
