"""Per-object annotations shared by the simulator suites (which write them) and the policy (which aligns
to them).

Every frame of a suite's dataset, and every observation of its env, carries K object slots under these keys.
They are alignment targets only: the policy never reads them at inference.

    observation.objects.present   (K,)    1.0 where the slot holds an object in this task, else 0.0
    observation.objects.class_id  (K,)    index into OBJECT_VOCABULARY (float, -1 where absent)
    observation.objects.pose      (K, 7)  world position xyz (m) and orientation quaternion wxyz
    observation.objects.box.<cam> (K, 4)  box in that camera image, [x0, y0, x1, y1] as fractions of width and
                                          height from segmentation rendering; all zero where not visible
"""

OBJECTS_PREFIX = "observation.objects"
OBJECTS_PRESENT = f"{OBJECTS_PREFIX}.present"
OBJECTS_CLASS_ID = f"{OBJECTS_PREFIX}.class_id"
OBJECTS_POSE = f"{OBJECTS_PREFIX}.pose"
OBJECTS_BOX_PREFIX = f"{OBJECTS_PREFIX}.box"
POSE_DIM = 7

# Suite-wide object names; a class id is an index into this tuple. Append only: ids are stored in datasets.
OBJECT_VOCABULARY: tuple[str, ...] = (
    "gripper",
    "puck",
    "goal",
    "door",
    "drawer",
    "button",
    "peg",
    "hole",
    "window",
    "faucet",
    "left gripper",
    "right gripper",
    "cube",
    "socket",
)


def is_object_key(key: str) -> bool:
    return key == OBJECTS_PREFIX or key.startswith(OBJECTS_PREFIX + ".")


def box_key(camera: str) -> str:
    return f"{OBJECTS_BOX_PREFIX}.{camera}"
