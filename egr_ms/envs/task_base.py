"""Base of the benchmark tasks: annotated skill segments, bookkeeping, evidence, snapshots.

A task is a sequence of ``Segment``s (NAV: drive the base to the next work place; MAN: reach, grasp, place,
press or slide with one arm). Per env it keeps the current segment index and advances it when
``segment_success(k)`` holds; the task succeeds when every segment is done. Subclasses (one file per task)
declare ``SEGMENTS`` and implement ``_load_scene``, ``_initialize_episode`` (calling ``_begin_episode``) and
``segment_success``, and add task parts to ``evaluate`` through ``_task_metrics``.

Every step's ``info`` carries, batched: ``success``, ``segment`` (index of the current segment),
``segment_success`` (the segment finished at this step), ``evidence`` (B, 4) over
``layout.SENSORS``, ``gate`` (B,), ``focal_area`` / ``inter_area`` (B, 3) raw camera areas,
``tactile_contact`` (evidence and areas only in obs modes with the cameras' segmentation, such as the
demonstrations' ``rgb+segmentation``). ``instructions`` holds one language instruction per env. In the state
obs modes ``obs["extra"]`` carries the task's privileged state (``_get_obs_extra``); image modes never do.

Snapshots: ``get_state_dict`` adds the task's bookkeeping under ``"task"`` (segment, active arm, colours and
colour indices, work places ..., nested as in an HDF5 file: ``task/color/block``, each (B, D)), so
``set_state_dict`` restores a frame exactly, from batched tensors or from one frame of a demo file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import common, sapien_utils

from egr_ms import evidence as ev
from egr_ms import layout, sensors
from egr_ms.envs import distractors as ds
from egr_ms.envs import room
from egr_ms.envs.base_env import BimanualEnv, as_batch
from egr_ms.envs.distractors import Distractors, scatter_offsets

SKILLS = ("NAV", "MAN")
ARMS = ("left", "right")


@dataclass(frozen=True)
class Segment:
    """One annotated skill segment of a task (data only)."""

    name: str  # e.g. "drive_to_table", "pick", "place"
    skill: str  # "NAV" or "MAN"
    focal: tuple[str, ...]  # env attributes naming the focal actors (the manipulated / sought objects)
    interaction: tuple[str, ...] = ()  # receptacles or targets the focal objects interact with
    arm: str | None = None  # "left", "right", "episode" (the episode's active arm) or None (NAV)
    touch: str = "sparse"  # tactile evidence: "sparse" (contact with a task object) or "rich" (phi_task)
    budget: int = 120  # horizon budget in control steps for a rollout of this segment
    # MAN: the arm already holds or presses the focal object when the segment starts (place, release, retrieve),
    # unlike an approach (pick, press, push, grasp); the report gives the two their own rows
    starts_in_contact: bool = False

    def __post_init__(self):
        if self.skill not in SKILLS:
            raise ValueError(f"segment {self.name!r}: unknown skill {self.skill!r}; choose from {SKILLS}")
        if self.touch not in ("sparse", "rich"):
            raise ValueError(f"segment {self.name!r}: unknown touch regime {self.touch!r}; choose sparse, rich")
        if self.skill == "MAN" and self.arm is None:
            raise ValueError(f"MAN segment {self.name!r} needs an arm")
        if self.starts_in_contact and self.skill != "MAN":
            raise ValueError(f"segment {self.name!r}: only a MAN segment can start in contact")

    @property
    def relevant_dims(self) -> list[int]:
        return layout.relevant_dims(self.skill)


class SegmentedTask(BimanualEnv):
    # What the rest of the package knows of a task class (the task registry, ``envs.tasks``, reads them):
    TOUCH: bool = False  # a touch task: its segments are curated and reported as the "touch" kind, not NAV / MAN
    EXPERT: str = ""  # "module:Class" of its scripted expert (imported on first use, ``demos.experts``)
    SEGMENTS: tuple[Segment, ...] = ()
    INSTRUCTION: str = ""  # format string over the episode's ``instruction_slots``
    COLOR_SLOTS: dict[str, str] = {}  # instruction field -> task variable with a palette index (``draw_colors``)
    # frames a demonstration keeps recording after the task succeeds, its expert holding still (labelled as the
    # last segment); a task whose last segment ends in a stop sets it, so that demos show the stop
    SETTLE_STEPS: int = 0
    # A NAV segment succeeds with the base this near its work place: where the next MAN segment can still be done
    # by its expert (results/diagnosis/nav_tolerance.md). It was 4 cm and 0.1 rad, tighter than the task needs
    # (results/diagnosis/README.md, section 7)
    NAV_POS_TOL: float = 0.08
    NAV_YAW_TOL: float = 0.15
    evidence_config = ev.DEFAULT
    # rich-contact segments' phi_task references: ((R, D) unit signatures, (H, W, 3) background image)
    tactile_references: tuple[torch.Tensor, torch.Tensor] | None = None

    def __init__(self, *args, distractors: str | ds.DistractorSet = ds.DEFAULT, **kwargs):
        # the set's actors are built with the scene (``_load_agent``), inside ``BaseEnv.__init__``: resolve it first.
        # A set object rather than its name reaches worker processes that never registered it (Suite 2)
        self.distractor_set = ds.get_distractor_set(distractors)
        super().__init__(*args, **kwargs)

    @property
    def _default_human_render_camera_configs(self):
        # every task lives in the same room: look down at it from above the -y wall
        pose = sapien_utils.look_at([0.0, -4.2, 4.4], [0.0, -0.3, 0.0])
        return CameraConfig("render_camera", pose, 320, 320, 1.2, 0.01, 20)

    # ------------------------------------------------------------------ bookkeeping
    def _load_agent(self, options: dict):
        super()._load_agent(options)
        # built with every task scene (ManiSkill loads the agent just before the scene); parked until used
        self.distractors = Distractors(self.scene, self.distractor_set)

    def _after_reconfigure(self, options: dict):
        super()._after_reconfigure(options)
        b = self.num_envs
        self.segment = torch.zeros(b, dtype=torch.long, device=self.device)
        self.active_arm = torch.zeros(b, dtype=torch.long, device=self.device)  # index into ARMS
        self._colors: dict[str, torch.Tensor] = {}  # actor attribute -> (B, 4)
        # per-episode task variables (work places, targets ...): (B, ...) tensors, saved in snapshots
        self.task_vars: dict[str, torch.Tensor] = {}
        self._build_id_tables()

    def _actor_ids(self, names: tuple[str, ...]) -> torch.Tensor:
        """(B, K) per-scene segmentation ids of the actors named by env attributes."""
        cols = [getattr(self, n).per_scene_id.to(self.device).long().reshape(-1).expand(self.num_envs)
                for n in names]
        return torch.stack(cols, -1) if cols else torch.full((self.num_envs, 0), -1, device=self.device)

    def _build_id_tables(self):
        """(S, B, K) focal and interaction id tables, -1 padded, indexed by the current segment."""
        def table(key):
            rows = [self._actor_ids(getattr(s, key)) for s in self.SEGMENTS]
            k = max([r.shape[1] for r in rows] + [1])
            out = torch.full((len(rows), self.num_envs, k), -1, dtype=torch.long, device=self.device)
            for i, r in enumerate(rows):
                out[i, :, : r.shape[1]] = r
            return out

        self._focal_ids = table("focal")
        self._inter_ids = table("interaction")
        self._rich = torch.tensor([s.touch == "rich" for s in self.SEGMENTS], device=self.device)

    def _begin_episode(self, env_idx: torch.Tensor, arm: torch.Tensor | None = None):
        """Reset the bookkeeping of ``env_idx``: segment 0, the active arm; distractors parked."""
        self.segment[env_idx] = 0
        self.distractors.park(env_idx)
        if arm is not None:
            self.active_arm[env_idx] = arm.to(self.device).long()

    def _instruction_slots(self, i: int) -> dict:
        """Values for ``INSTRUCTION``'s fields in env i, from task variables (so snapshots restore them)."""
        slots = {"arm": ARMS[int(self.active_arm[i])]}
        return slots | {k: room.COLOR_NAMES[int(self.task_vars[v][i])] for k, v in self.COLOR_SLOTS.items()}

    @classmethod
    def language(cls) -> list[str]:
        """Instructions holding every word this task's can (the template's, each arm, each colour): a tokenizer
        built from them reads every episode of the task, not only the colours a demo set happened to draw."""
        return [cls.INSTRUCTION.format(**{"arm": a} | dict.fromkeys(cls.COLOR_SLOTS, c))
                for a in ARMS for c in room.COLOR_NAMES]

    @property
    def instructions(self) -> list[str]:
        """One language instruction per env."""
        return [self.INSTRUCTION.format(**self._instruction_slots(i)) for i in range(self.num_envs)]

    def _rand(self, env_idx: torch.Tensor, low, high, *shape: int) -> torch.Tensor:
        """(b, *shape) uniform samples from the per-env episode RNGs (same draws on CPU and GPU)."""
        x = self._batched_episode_rng[env_idx.cpu().numpy()].uniform(low, high, size=shape)
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def _randint(self, env_idx: torch.Tensor, n: int) -> torch.Tensor:
        """(b,) integers in [0, n) from the per-env episode RNGs."""
        x = self._batched_episode_rng[env_idx.cpu().numpy()].randint(0, n)
        return torch.as_tensor(x, dtype=torch.long, device=self.device)

    def _rand_pose(self, env_idx: torch.Tensor, x: tuple, y: tuple, yaw: tuple) -> torch.Tensor:
        """(b, 3) planar poses (x, y, yaw) drawn uniformly from the given ranges."""
        return torch.stack([self._rand(env_idx, *x), self._rand(env_idx, *y), self._rand(env_idx, *yaw)], -1)

    def _place_on_floor(self, name: str, env_idx: torch.Tensor, x: tuple, y: tuple, yaw: tuple):
        """Put furniture actor ``name`` at a random floor pose; returns its (b, 2) xy and (b,) yaw."""
        pose = self._rand_pose(env_idx, x, y, yaw)
        xy, turn = pose[:, :2], pose[:, 2]
        room.place(getattr(self, name), torch.cat([xy, torch.zeros_like(xy[:, :1])], -1), turn)
        return xy, turn

    def _draw_side(self, env_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(b,) active arm index (0 left, 1 right) and (b,) its side's sign along y (+1: the left arm)."""
        side = self._randint(env_idx, 2)
        return side, 1.0 - 2.0 * side.float()

    def draw_colors(self, env_idx: torch.Tensor, var: str, actors: tuple[str, ...],
                    avoid: torch.Tensor | None = None) -> torch.Tensor:
        """Draw a training-palette colour per env (never ``avoid``'s), paint ``actors`` with it and keep its
        index in task variable ``var`` (for the instruction and snapshots). Returns the (b,) indices."""
        n = len(room.COLOR_NAMES)
        idx = self._randint(env_idx, n) if avoid is None else (avoid + 1 + self._randint(env_idx, n - 1)) % n
        rgba = room.palette_tensor([room.COLOR_NAMES[i] for i in idx.tolist()])
        for name in actors:
            self.set_colors(name, rgba, env_idx)
        self.set_var(var, idx, env_idx)
        return idx

    def set_colors(self, name: str, rgba: torch.Tensor, env_idx: torch.Tensor):
        """Colour actor attribute ``name`` per env and remember it for snapshots."""
        if name not in self._colors:
            self._colors[name] = torch.ones(self.num_envs, 4, device=self.device)
        self._colors[name][env_idx] = rgba.to(self.device)
        room.set_color(getattr(self, name), rgba, env_idx)

    def set_var(self, name: str, value: torch.Tensor, env_idx: torch.Tensor):
        """Set rows ``env_idx`` of task variable ``name`` (created on first use with value's trailing shape)."""
        value = value.to(self.device)
        if name not in self.task_vars:
            self.task_vars[name] = torch.zeros(self.num_envs, *value.shape[1:], dtype=value.dtype, device=self.device)
        self.task_vars[name][env_idx] = value

    def nav_goal(self, k: int) -> torch.Tensor:
        """(B, 3) work place (x, y, yaw) of segment k, a NAV segment: task variable ``nav_goal_{j}`` for the
        task's j-th NAV segment (counting from 0), or ``nav_goal`` in a task with one."""
        if self.SEGMENTS[k].skill != "NAV":
            raise ValueError(f"segment {k} ({self.SEGMENTS[k].name}) is not a NAV segment")
        j = sum(s.skill == "NAV" for s in self.SEGMENTS[:k])
        return self.task_vars.get(f"nav_goal_{j}", self.task_vars.get("nav_goal"))

    def base_to_work_place(self) -> torch.Tensor:
        """(B,) base distance to the work place of the current segment (a MAN segment's is that of the NAV
        segment before it; zero before any NAV segment)."""
        goals, last = [], torch.zeros(self.num_envs, 3, device=self.device)
        for k, seg in enumerate(self.SEGMENTS):
            last = self.nav_goal(k) if seg.skill == "NAV" else last
            goals.append(last)
        if not any(s.skill == "NAV" for s in self.SEGMENTS):
            return torch.zeros(self.num_envs, device=self.device)
        k = self.segment.clamp(max=len(self.SEGMENTS) - 1)
        goal = torch.stack(goals)[k, torch.arange(self.num_envs, device=self.device)]
        return torch.linalg.norm(self.agent.base_pose[:, :2] - goal[:, :2], dim=-1)

    def base_near(self, goal: torch.Tensor, pos_tol: float | None = None, yaw_tol: float | None = None
                  ) -> torch.Tensor:
        """(B,) bool: the base is within ``pos_tol`` m and ``yaw_tol`` rad of ``goal`` (B, 3: x, y, yaw); by
        default the NAV tolerance (``NAV_POS_TOL``, ``NAV_YAW_TOL``)."""
        pos_tol = self.NAV_POS_TOL if pos_tol is None else pos_tol
        yaw_tol = self.NAV_YAW_TOL if yaw_tol is None else yaw_tol
        base = self.agent.base_pose
        dyaw = room.wrap_angle(base[:, 2] - goal[:, 2])
        return (torch.linalg.norm(base[:, :2] - goal[:, :2], dim=-1) < pos_tol) & (dyaw.abs() < yaw_tol)

    def grasped_by_active_arm(self, actor, min_force: float = 0.5) -> torch.Tensor:
        """(B,) bool: the episode's active arm grasps ``actor``."""
        g = torch.stack([self.agent.is_grasping(s, actor, min_force) for s in ARMS], -1)  # (B, 2)
        return g.gather(1, self.active_arm[:, None])[:, 0]

    def held_by_any_arm(self, actor, min_force: float = 0.1) -> torch.Tensor:
        """(B,) bool: either gripper still holds ``actor`` (a place is only done once it is released)."""
        return torch.stack([self.agent.is_grasping(s, actor, min_force) for s in ARMS], -1).any(-1)

    def active_tcp(self) -> torch.Tensor:
        """(B, 3) world position of the active arm's tool centre."""
        tcp = torch.stack([self.agent.tcp[s].pose.p for s in ARMS], 1)  # (B, 2, 3)
        return tcp[torch.arange(self.num_envs, device=self.device), self.active_arm]

    def segment_arm(self, k: int) -> torch.Tensor:
        """(B,) arm index (0 left, 1 right) of segment k; -1 for NAV."""
        arm = self.SEGMENTS[k].arm
        if arm is None:
            return torch.full_like(self.active_arm, -1)
        if arm == "episode":
            return self.active_arm.clone()
        return torch.full_like(self.active_arm, ARMS.index(arm))

    # ------------------------------------------------------------------ success
    def segment_success(self, k: int) -> torch.Tensor:
        """(B,) bool: segment k's success criterion holds now. Implemented by each task."""
        raise TypeError(f"{type(self).__name__} must implement segment_success(k)")

    def _task_metrics(self) -> dict:
        """Extra batched task parts for ``evaluate`` (distances, grasp flags ...)."""
        return {}

    def evaluate(self):
        n = len(self.SEGMENTS)
        done = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        for k in range(n):
            here = self.segment == k
            if here.any():
                done = torch.where(here, self.segment_success(k), done)
        # advancing here is the task's only side effect: one segment at most per evaluation
        self.segment = torch.where(done, self.segment + 1, self.segment).clamp(max=n)
        return dict(success=self.segment >= n, segment=self.segment.clone(), segment_success=done,
                    **self._task_metrics())

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float()

    # ------------------------------------------------------------------ evidence
    def _current(self, table: torch.Tensor) -> torch.Tensor:
        k = self.segment.clamp(max=len(self.SEGMENTS) - 1)
        return table[k, torch.arange(self.num_envs, device=self.device)]  # (B, K)

    def _evidence(self, obs: dict) -> dict:
        focal, inter = self._current(self._focal_ids), self._current(self._inter_ids)
        segs = [obs["sensor_data"][c]["segmentation"][..., 0].to(self.device) for c in layout.CAMERAS]
        a_f = torch.cat([ev.area_fraction(s[:, None], focal) for s in segs], -1)  # (B, 3)
        a_i = torch.cat([ev.area_fraction(s[:, None], inter) for s in segs], -1)
        E_cam, _, s_cam = ev.vision_evidence(a_f, a_i, self.evidence_config)
        contact_id = obs["extra"]["tactile_contact_id"].to(self.device)
        e_tac = ev.sparse_tactile_evidence(contact_id, torch.cat([focal, inter], -1))
        if self.tactile_references is not None and bool(self._rich.any()):
            img = obs["sensor_data"][layout.TACTILE]["rgb"].to(self.device)
            refs, bg = self.tactile_references
            phi = ev.rich_tactile_evidence(img, refs.to(self.device), bg.to(self.device))
            rich = self._rich[self.segment.clamp(max=len(self.SEGMENTS) - 1)]
            e_tac = torch.where(rich, phi, e_tac)
        E, G = ev.combine(E_cam, s_cam, e_tac, self.evidence_config)
        return dict(evidence=E, gate=G, focal_area=a_f, inter_area=a_i)

    def _get_obs_with_sensor_data(self, info: dict, apply_texture_transforms: bool = True) -> dict:
        obs = super()._get_obs_with_sensor_data(info, apply_texture_transforms)
        if all("segmentation" in obs["sensor_data"][c] for c in layout.CAMERAS):  # not in obs_mode "rgb"
            info.update(self._evidence(obs))  # ManiSkill returns this same info dict from step / reset
        info["tactile_contact"] = obs["extra"]["tactile_contact"]
        return obs

    # ------------------------------------------------------------------ state observations
    @property
    def privileged_obs(self) -> bool:
        """The obs mode carries the task's ground truth (``state``, ``state_dict``; ManiSkill's own test)."""
        return "state" in self.obs_mode

    def _get_obs_extra(self, info: dict) -> dict:
        """Privileged task state in the state obs modes, as ManiSkill's tasks give it (image modes: none, so no
        policy or demo file sees it): ``segment`` (B, 1), ``active_arm`` (B, 2) one-hot, ``<actor>_pose`` (B, 7)
        of every actor a segment names (focal and interaction), ``work_place_<j>`` (B, 3) of the j-th NAV
        segment. Tasks add their relative vectors and latches after calling this."""
        obs = super()._get_obs_extra(info)
        if not self.privileged_obs:
            return obs
        obs["segment"] = self.segment[:, None].float()
        obs["active_arm"] = torch.nn.functional.one_hot(self.active_arm, len(ARMS)).float()
        names = dict.fromkeys(n for s in self.SEGMENTS for n in (*s.focal, *s.interaction))
        obs |= {f"{n}_pose": getattr(self, n).pose.raw_pose for n in names}
        nav = [k for k, s in enumerate(self.SEGMENTS) if s.skill == "NAV"]
        obs |= {f"work_place_{j}": self.nav_goal(k) for j, k in enumerate(nav)}
        return obs

    def tcp_to(self, actor) -> torch.Tensor:
        """(B, 3) from the active arm's tool centre to ``actor``'s origin."""
        return actor.pose.p - self.active_tcp()

    # ------------------------------------------------------------------ distractors
    PLACEMENTS = ds.PLACEMENTS

    def place_distractors(self, where: str | None = None, camera: str | None = None, count: int | None = None,
                          seed: int = 0, env_idx: torch.Tensor | None = None) -> None:
        """Put the first ``count`` actors of the env's distractor set into the scene (RealDistractor), after a reset
        or snapshot restore. ``where=None`` places them as the set declares (``distractor_set.placement``: where, and
        the camera unless one is given); ``count=None`` is the placement's count.

        ``where="camera"``: on the surface a camera looks at (from its own position picture, so the objects
        rest in its view whatever it sees: floor, table, shelf), across the middle of its picture.
        ``where="beside"``: in the camera's view too, toward its picture's sides and off the current segment's
        task objects, so that they stand beside what the arm works on (RodCode's rod, in the right wrist's
        view) instead of on it. Where the camera sees nothing but task objects (BoardCrack's right wrist, close
        over its board), actors in its view would be in the pad's way: they stopped the scripted expert's slide
        (``scripts/diagnosis/touch_distractor_control.py``), so there they go where the head camera looks instead.
        ``where="surface"``: on the support of the current segment's focal object, 10-16 cm from it.
        Call ``get_obs()`` afterwards for the new view.
        """
        placement = self.distractor_set.placement
        if where is None:
            where, camera = placement.where, placement.camera if camera is None else camera
        count = placement.count if count is None else count
        if where not in self.PLACEMENTS:
            raise ValueError(f"unknown distractor placement {where!r}; choose from {', '.join(self.PLACEMENTS)}")
        if not 1 <= count <= len(self.distractors):
            raise ValueError(f"count must be in 1..{len(self.distractors)}, got {count}")
        if where != "surface" and camera not in layout.CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; choose from {', '.join(layout.CAMERAS)}")
        idx = torch.arange(self.num_envs, device=self.device) if env_idx is None else env_idx.to(self.device)
        rngs = [np.random.RandomState(seed * 1000 + i) for i in idx.tolist()]
        self.distractors.park(idx)
        middle = torch.linspace(0.3, 0.7, count) if count > 1 else torch.tensor([0.5])
        if where == "camera":
            points = self._camera_surface_points(camera, middle)[0][idx]
        elif where == "beside":
            task_ids = torch.cat([self._current(self._focal_ids), self._current(self._inter_ids)], -1)
            sides = torch.linspace(0.1, 0.9, count) if count > 1 else torch.tensor([0.1])
            points, off_task = self._camera_surface_points(camera, sides, exclude=task_ids)
            head = self._camera_surface_points(sensors.names(role="head")[0], middle)[0]
            points = torch.where(off_task[:, None, None], points, head)[idx]
        else:
            points = self._surface_points_near_focal(idx, rngs, count)
        for k in range(count):
            yaw = torch.tensor([r.uniform(-np.pi, np.pi) for r in rngs], dtype=torch.float32, device=self.device)
            self.distractors.put(k, points[:, k], yaw)

    def _camera_surface_points(self, camera: str, columns: torch.Tensor,
                               exclude: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """World points of the scene (not the robot) that the camera sees in the middle band of its picture: for
        each column (a fraction of the width), the usable pixel nearest to it at 65% of the height. Returns the
        points (B, len(columns), 3) and (B,) bool: True where they avoid the (B, K) ``exclude`` ids (where the
        band shows nothing else, they lie on them)."""
        cam = self.scene.sensors[camera]
        self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        cam.capture()
        data = cam.camera.get_picture(["PositionSegmentation"])[0].to(self.device)  # (B, H, W, 4), GL frame, mm
        b, h, w = data.shape[:3]
        own = [link.per_scene_id for link in self.agent.robot.links] + [a.per_scene_id for a in self.distractors.actors]
        own = torch.cat([x.reshape(-1) for x in own]).to(self.device).unique()
        seg = data[..., 3].long()
        rows = torch.arange(h, device=self.device)
        band = (rows >= int(0.35 * h)) & (rows <= int(0.9 * h))
        ok = (seg > 0) & ~torch.isin(seg, own) & band[None, :, None]  # (B, H, W)
        avoided = torch.ones(b, dtype=torch.bool, device=self.device)
        if exclude is not None:
            off = ok & ~(seg[..., None] == exclude.to(self.device)[:, None, None, :]).any(-1)
            avoided = off.flatten(1).any(-1)
            ok = torch.where(avoided[:, None, None], off, ok)
        yy, xx = torch.meshgrid(rows.float(), torch.arange(w, device=self.device).float(), indexing="ij")
        picks = []
        for t in columns.tolist():  # nearest usable pixel to each target point (row 0.65 h, column t w)
            d = (yy - 0.65 * h) ** 2 + (xx - t * (w - 1)) ** 2
            d = torch.where(ok, d[None], torch.full_like(d[None], float("inf")))
            picks.append(d.reshape(b, -1).argmin(-1))
        flat = data[..., :3].reshape(b, -1, 3).float() / 1000.0
        pix = torch.stack([flat[torch.arange(b), p] for p in picks], 1)  # (B, count, 3)
        gl2world = cam.get_params()["cam2world_gl"].to(self.device)  # (B, 4, 4)
        hom = torch.cat([pix, torch.ones_like(pix[..., :1])], -1)
        return (gl2world[:, None] @ hom[..., None])[..., :3, 0], avoided

    def _surface_points_near_focal(self, idx: torch.Tensor, rngs, count: int) -> torch.Tensor:
        k = int(self.segment[idx[0]].clamp(max=len(self.SEGMENTS) - 1))
        focal = getattr(self, self.SEGMENTS[k].focal[0])
        meshes = focal.get_collision_meshes(to_world_frame=True)
        if not meshes:  # e.g. a touch feature: a visual mark in the board, nothing to stand beside
            raise ValueError(f"distractor placement 'surface': the focal actor {self.SEGMENTS[k].focal[0]!r} of "
                             f"segment {self.SEGMENTS[k].name!r} has no collision mesh; use where='camera'")
        out = []
        for row, i in enumerate(idx.tolist()):
            mesh = meshes[i] if len(meshes) > 1 else meshes[0]
            lo, hi = mesh.bounds
            centre = (lo + hi) / 2
            off = scatter_offsets(rngs[row], count, 0.10, 0.16)
            out.append([[centre[0] + dx, centre[1] + dy, lo[2]] for dx, dy in off])
        return torch.tensor(np.array(out), dtype=torch.float32, device=self.device)

    # ------------------------------------------------------------------ snapshots
    def _task_state(self) -> dict[str, torch.Tensor]:
        """Bookkeeping that is not simulator state, each entry (B, D). Tasks with more (targets, goals) extend it.

        Flat like ManiSkill's own states (``env_states`` (T+1, D) in its trajectory files): its replay tool
        indexes a frame's state as ``[-1, :]`` and fails on a scalar per env (segment, active arm, colour index).
        """
        state = {"segment": self.segment, "active_arm": self.active_arm}
        state |= {f"color/{k}": v for k, v in self._colors.items()}
        state |= {f"var/{k}": v for k, v in self.task_vars.items()}
        return {k: v.reshape(self.num_envs, -1) for k, v in state.items()}

    def _set_task_state(self, state: dict, env_idx: torch.Tensor):
        """Restore rows ``env_idx`` from ``state`` (values batched or one env's, flat or not: ``as_batch``)."""
        for key, value in state.items():
            if key.startswith("color/"):
                name = key[len("color/"):]
                self.set_colors(name, self._batch_like(value, self._colors.get(name))[env_idx], env_idx)
            elif key.startswith("var/"):
                name = key[len("var/"):]
                self.set_var(name, self._batch_like(value, self.task_vars.get(name))[env_idx], env_idx)
            else:
                own = getattr(self, key)
                own[env_idx] = as_batch(value, own)[env_idx].to(own.dtype)

    def _batch_like(self, value, like: torch.Tensor | None) -> torch.Tensor:
        """``as_batch`` against the env's tensor; a variable this episode lacks is created as given (batched)."""
        if like is None:
            return common.to_tensor(value, self.device)
        return as_batch(value, like)

    def get_state_dict(self):
        state = super().get_state_dict()
        state["task"] = _nested({k: v.clone() for k, v in self._task_state().items()})
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None):
        state = dict(ds.drop_other_distractors(state, self.scene.state_dict_registry.actors))
        task = state.pop("task", None)
        super().set_state_dict(state, env_idx)
        idx = torch.arange(self.num_envs, device=self.device) if env_idx is None else env_idx.to(self.device)
        if task is not None:
            self._set_task_state(dict(_flat_items(task)), idx)


def _nested(flat: dict) -> dict:
    """A dict with "/"-joined keys as nested dicts (``color/block`` -> ``{"color": {"block": ...}}``): the layout the
    state has in an HDF5 file, which ManiSkill's replay tool walks key by key alongside the live state."""
    tree: dict = {}
    for key, value in flat.items():
        *parents, leaf = key.split("/")
        node = tree
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree


def _flat_items(tree: dict, prefix: str = ""):
    """(key, value) pairs of a nested dict with "/"-joined keys: task states read back from HDF5 come nested
    (``color/block`` is a group there)."""
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _flat_items(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", v
