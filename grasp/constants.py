"""Constants shared by training, export and the service (one definition each; stated in docs/conventions.md).

WIDTH_SCALE: the width output map is the gripper opening in pixels divided by this.
CHANNELS: the order of the network's input channels.
SIZE_MULTIPLE: the network's input height and width must be multiples of this.
CROP_SIZE: the training crop (pixels, square).
"""

WIDTH_SCALE = 150.0
CHANNELS = ("depth", "r", "g", "b")
SIZE_MULTIPLE = 32
CROP_SIZE = 224

# Rectangle metric thresholds (docs/conventions.md, "Evaluation").
IOU_THRESHOLD = 0.25
ANGLE_THRESHOLD_DEG = 30.0

# Metres per unit of integer depth (16-bit PNG, uint16 arrays) unless a request says otherwise:
# millimetres, as RealSense-style cameras and the Cornell-format files store it.
DEFAULT_DEPTH_SCALE = 0.001

# Decoding defaults (docs/conventions.md, "Output maps", at 224 x 224).
DECODE_MIN_DISTANCE = 20
DECODE_THRESHOLD = 0.2
