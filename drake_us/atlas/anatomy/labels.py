"""Label values of the anatomical arm's MRI-like label volume (uint8)."""

LABEL_NAMES = (
    "background",
    "skin",
    "fat",
    "muscle",
    "humerus",
    "radius_bone",
    "ulna",
    "brachial_artery",
    "radial_artery",
    "ulnar_artery",
    "brachial_vein",
    "radial_vein",
    "ulnar_vein",
)

# name -> uint8 value: background = 0, then 1..12 in the order above.
LABELS: dict[str, int] = {name: value for value, name in enumerate(LABEL_NAMES)}

ARTERIES = ("brachial_artery", "radial_artery", "ulnar_artery")
VEINS = ("brachial_vein", "radial_vein", "ulnar_vein")
VESSELS = ARTERIES + VEINS
