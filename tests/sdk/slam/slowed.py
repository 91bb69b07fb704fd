"""A test helper: the same frames from a camera that runs slower than real time."""

from __future__ import annotations

from aceslam.io.sequence import RGBDSequence


class Slowed(RGBDSequence):
    """A sequence whose camera runs ``factor`` times slower (timestamps and ground truth stretched):
    the same frames, more wall clock per frame, so a loaded test machine keeps up."""

    def __init__(self, base: RGBDSequence, factor: float) -> None:
        self.base, self.factor, self.name = base, factor, base.name

    @property
    def intrinsics(self):
        return self.base.intrinsics

    @property
    def timestamps_F(self):
        return self.base.timestamps_F * self.factor

    def frame(self, i):
        f = self.base.frame(i)
        return type(f)(index=f.index, timestamp=f.timestamp * self.factor, rgb_HW3=f.rgb_HW3, depth_HW=f.depth_HW)

    @property
    def ground_truth(self):
        gt = self.base.ground_truth
        return type(gt)(gt.timestamps_F * self.factor, gt.world_from_cam_F44)
