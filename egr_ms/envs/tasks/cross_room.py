"""Drive across the room through a doorway to a cabinet and push its drawer in with the arm on its side."""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Actor

from egr_ms.envs import room
from egr_ms.envs.task_base import Segment, SegmentedTask

DOOR_HALF_WIDTH = 0.85  # post centres at +-this: 1.6 m clear, so the downward wrist cameras pass the posts unseen
# The doorway's work place is this far before the frame: nearer, the posts leave the head camera's view
# (its lower corners are hidden by the arms) and, with the base turned, enter the wrist cameras' view.
APPROACH = 1.2
POST_HALF = (0.05, 0.05, 0.80)
CAB_HALF = (0.20, 0.40)  # cabinet half depth (x, the front faces -x) and half width
CAB_TOP = 0.76  # the drawer front (0.62-0.76 m) covers fingers and hand at rest height: a push meets only it
DRAWER_HALF = (0.15, 0.12, 0.07)  # its top is flush with the cabinet top; slides in an open-top channel
DRAWER_OUT = 0.06  # how far the drawer sticks out of the cabinet front at the start
SLOT_GAP = 0.004  # side clearance of the drawer in its channel
PUSH = 0.03  # success: the drawer pushed in by at least this much
REACH = 0.565  # base centre to the drawer front at the work place: the hand front is ~2 cm from it
# The arm reaches only ~11 cm forward of its rest TCP at drawer height, so the cabinet work place is
ARM_Y = 0.23  # lateral offset of each arm's rest TCP from the base centre


def _build_cabinet(scene) -> Actor:
    """Kinematic cabinet (origin: footprint centre on the floor) with a channel for the drawer at its top."""
    hx, hy = CAB_HALF
    dz, ch = DRAWER_HALF[2], DRAWER_HALF[1] + SLOT_GAP  # channel half height, half width
    z0 = CAB_TOP - 2 * dz  # channel floor
    side = (hy - ch) / 2
    boxes = [([hx, hy, z0 / 2], [0, 0, z0 / 2]),
             ([hx, side, dz], [0, ch + side, z0 + dz]), ([hx, side, dz], [0, -ch - side, z0 + dz]),
             ([0.02, ch, dz], [hx - 0.02, 0, z0 + dz])]  # back stop
    return room.build_compound(scene, "cabinet", boxes, (0.85, 0.84, 0.80, 1.0))


def _build_drawer(scene) -> Actor:
    """Dynamic drawer: light, with enough friction on the channel floor that it stops when no longer pushed."""
    builder = scene.create_actor_builder()
    mat = sapien.physx.PhysxMaterial(static_friction=0.6, dynamic_friction=0.5, restitution=0.0)
    builder.add_box_collision(half_size=DRAWER_HALF, material=mat, density=150)
    builder.add_box_visual(half_size=DRAWER_HALF, material=room.TRAIN_PALETTE["blue"])
    builder.initial_pose = sapien.Pose([0, 0, -3])
    return builder.build("drawer")


@register_env("EGR-CrossRoom-v0", max_episode_steps=400)
class CrossRoomEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives across the striped room up to a free-standing door frame, through it to a cabinet on
    the far side, and pushes the cabinet's drawer in with the arm in front of it. While it drives, the wrist
    cameras see only the floor stripes (until the cabinet is under them); the head camera sees the door
    frame, then the cabinet through it.

    **Randomizations:**
    - door frame centre x in [0.0, 0.3] m, y in [-0.5, 0.5] m, yaw in [-0.2, 0.2] rad
    - robot start in the door frame's frame: 2.2-2.5 m before it, +-0.4 m sideways, yaw +-0.4 rad from it
    - cabinet centre x in [1.95, 2.3] m, y = door y +-0.4 m, yaw in [-0.3, 0.3] rad
    - side (left / right arm) uniform; door and drawer colours: two different ones of the training palette

    **Success Conditions:**
    - drive_to_doorway: base within the NAV tolerance (8 cm, 0.15 rad) of the point 1.2 m before the door frame's
      centre, facing through it
    - drive_to_cabinet: base within the NAV tolerance (8 cm, 0.15 rad) of the work place, the active arm in front of
      the drawer
    - push_drawer: the drawer is 3 cm or more further into the cabinet than at the start
    """
    EXPERT = "egr_ms.demos.experts.cross_room:CrossRoomExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_doorway", "NAV", focal=("doorway",), budget=100),
        Segment("drive_to_cabinet", "NAV", focal=("cabinet",), budget=160),
        Segment("push_drawer", "MAN", focal=("drawer",), interaction=("cabinet",), arm="episode", budget=60),
    )
    INSTRUCTION = "go through the {door} doorway and push the {drawer} drawer in with the {arm} hand"
    COLOR_SLOTS = {"door": "doorway_color", "drawer": "drawer_color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        w = DOOR_HALF_WIDTH
        self.doorway = room.build_compound(self.scene, "doorway", [
            (list(POST_HALF), [0, w, POST_HALF[2]]), (list(POST_HALF), [0, -w, POST_HALF[2]]),
            ([POST_HALF[0], w + POST_HALF[1], 0.05], [0, 0, 2 * POST_HALF[2] + 0.05])])  # lintel
        self.cabinet = _build_cabinet(self.scene)
        self.drawer = _build_drawer(self.scene)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            zeros = torch.zeros(b, 1)
            d_xy = torch.stack([self._rand(env_idx, 0.0, 0.3), self._rand(env_idx, -0.5, 0.5)], -1)
            d_yaw = self._rand(env_idx, -0.2, 0.2)
            room.place(self.doorway, torch.cat([d_xy, zeros], -1), d_yaw)
            start_local = torch.stack([-self._rand(env_idx, 2.2, 2.5), self._rand(env_idx, -0.4, 0.4)], -1)
            start = torch.cat([room.local_to_world(d_xy, d_yaw, start_local),
                               (d_yaw + self._rand(env_idx, -0.4, 0.4))[:, None]], -1)
            c_xy = torch.stack([self._rand(env_idx, 1.95, 2.3), d_xy[:, 1] + self._rand(env_idx, -0.4, 0.4)], -1)
            c_yaw = self._rand(env_idx, -0.3, 0.3)
            room.place(self.cabinet, torch.cat([c_xy, zeros], -1), c_yaw)
            drawer_local = torch.tensor([[-CAB_HALF[0] - DRAWER_OUT + DRAWER_HALF[0], 0.0]]).expand(b, 2)
            drawer_xy = room.local_to_world(c_xy, c_yaw, drawer_local)
            room.place(self.drawer, torch.cat([drawer_xy, torch.full((b, 1), CAB_TOP - DRAWER_HALF[2])], -1), c_yaw)
            side, sign = self._draw_side(env_idx)  # the left arm is at +y: the base stands to the drawer's -y
            work_local = torch.stack([torch.full((b,), -CAB_HALF[0] - DRAWER_OUT - REACH), -sign * ARM_Y], -1)
            door_goal = room.local_to_world(d_xy, d_yaw, torch.tensor([[-APPROACH, 0.0]]).expand(b, 2))
            self.set_var("nav_goal_0", torch.cat([door_goal, d_yaw[:, None]], -1), env_idx)
            self.set_var("nav_goal_1", torch.cat([room.local_to_world(c_xy, c_yaw, work_local), c_yaw[:, None]], -1),
                         env_idx)
            self.set_var("drawer_start", torch.cat([drawer_xy, c_yaw[:, None]], -1), env_idx)
            self._reset_robot(env_idx, start)
            door_c = self.draw_colors(env_idx, "doorway_color", ("doorway",))
            self.draw_colors(env_idx, "drawer_color", ("drawer",), avoid=door_c)
            self._begin_episode(env_idx, arm=side)

    def drawer_pushed(self) -> torch.Tensor:
        """(B,) how far (m) the drawer has moved into the cabinet since the start of the episode."""
        start = self.task_vars["drawer_start"]
        inward = torch.stack([torch.cos(start[:, 2]), torch.sin(start[:, 2])], -1)  # the cabinet's +x
        return ((self.drawer.pose.p[:, :2] - start[:, :2]) * inward).sum(-1)

    def segment_success(self, k: int) -> torch.Tensor:
        if k == 0:
            return self.base_near(self.nav_goal(0))
        if k == 1:
            return self.base_near(self.nav_goal(1))
        return self.drawer_pushed() >= PUSH

    def _task_metrics(self) -> dict:
        return dict(base_to_goal=self.base_to_work_place(),
                    drawer_pushed=self.drawer_pushed(),
                    tcp_to_drawer=torch.linalg.norm(self.active_tcp() - self.drawer.pose.p, dim=-1))

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of doorway / cabinet / drawer, both work places
        if self.privileged_obs:
            obs.update(tcp_to_drawer=self.tcp_to(self.drawer), drawer_pushed=self.drawer_pushed()[:, None])
        return obs
