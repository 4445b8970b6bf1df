"""Frame ids of message headers: one vocabulary, named as the crane's URDF names its links."""
BASE = "base_link"                                    # the crane base: poses, joints, setpoints, the yard
CRANE_CAMERA_OPTICAL = "camera_optical_frame"         # the crane camera (x right, y down, z forward)
VIRTUAL_CAMERA_OPTICAL = "virtual_camera_optical_frame"   # the rendering service's virtual view
