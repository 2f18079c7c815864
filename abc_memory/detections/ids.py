"""The detection backends by name, and the id each writes into memory records' ``detector`` field.

The one list: the command lines' choices, the builders' checks and provenance all read it.
"""

#: backend -> the id written into memory records' ``detector`` field
DETECTOR_IDS = {"builtin": "builtin-skin-fg-v1", "jsonl": "jsonl", "hoa": "hoa"}
#: every backend, the default first
DETECTORS = tuple(DETECTOR_IDS)
#: the backends that read a detections file
FILE_KINDS = ("jsonl", "hoa")
