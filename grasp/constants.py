"""Constants shared by training, export and the service (one definition each, see SPEC.md).

WIDTH_SCALE: the width output map is the gripper opening in pixels divided by this.
CHANNELS: the order of the network's input channels.
SIZE_MULTIPLE: the network's input height and width must be multiples of this.
CROP_SIZE: the training crop (pixels, square).
"""

WIDTH_SCALE = 150.0
CHANNELS = ("depth", "r", "g", "b")
SIZE_MULTIPLE = 32
CROP_SIZE = 224
