"""Names and sizes of the segmentation network that code without torch needs."""

from __future__ import annotations

#: Name written into weights metadata; a file with another name is refused.
ARCHITECTURE = "semi-resnext-unet"
#: Bumped whenever the layer layout changes, so older files are refused with a clear message.
ARCHITECTURE_VERSION = 1
#: Network input side, in pixels.
INPUT_SIZE_PX = 64
