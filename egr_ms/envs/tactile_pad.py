"""The tactile pad as a ManiSkill sensor: the pad's depth camera plus the GelSight maths of ``tactile``.

It wraps the ``Camera`` ManiSkill builds from the agent's ``tactile`` camera config. Not being a ``Camera``
itself, ManiSkill's own observation loop leaves it alone (it would fetch a colour picture of the inside of
the pad); the env reads it through ``get_obs``.
"""

from __future__ import annotations

import torch
from mani_skill.sensors.base_sensor import BaseSensor
from mani_skill.sensors.camera import Camera

from egr_ms.envs import tactile


class TactilePad(BaseSensor):
    def __init__(self, camera: Camera, config: tactile.TactileConfig = tactile.DEFAULT):
        super().__init__(camera.config)
        self.camera_sensor = camera
        self.tactile_config = config

    def capture(self) -> None:
        self.camera_sensor.capture()

    def get_params(self) -> dict:
        return self.camera_sensor.get_params()

    def get_obs(self, **_) -> dict[str, torch.Tensor]:
        """``rgb`` (B, H, W, 3) uint8 GelSight image, ``segmentation`` (B, H, W, 1) ids of what the pad sees,
        ``contact`` (B,) bool, ``contact_id`` (B,) int64 (-1 without contact), ``pressed`` (B,) fraction."""
        # The pad camera uses the "default" shader: its Position picture is float32 metres, where the
        # minimal shader's is int16 millimetres, too coarse for a 2 mm gel.
        position, segmentation = self.camera_sensor.camera.get_picture(["Position", "Segmentation"])
        depth = -position[..., 2]
        seg = segmentation[..., 1].to(torch.int16)  # channel 1: actor / link ids, as ManiSkill reads it
        rgb, _ = tactile.gelsight_image(depth, self.tactile_config)
        in_contact, ids, pressed = tactile.contact(tactile.indentation(depth, self.tactile_config), seg,
                                                   self.tactile_config)
        return dict(rgb=rgb, segmentation=seg[..., None], contact=in_contact, contact_id=ids, pressed=pressed)

    def get_images(self, obs) -> torch.Tensor:
        return obs["rgb"]
