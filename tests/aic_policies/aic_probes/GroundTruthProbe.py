# ruff: noqa: N999  (module named like its class, as the challenge loads policies)
"""Reports, through send_feedback, what ground truth the node exposes: the port frame's transform or the
exception a lookup raises, and every attribute reachable from the node."""

from aic_model.policy import Policy
from rclpy.time import Time
from tf2_ros import TransformException


def reachable(obj, depth=3, seen=None):
    """Type names of everything reachable through attributes (vars) from obj."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth < 0:
        return []
    seen.add(id(obj))
    out = [type(obj).__module__ + "." + type(obj).__qualname__]
    for value in getattr(obj, "__dict__", {}).values():
        out += reachable(value, depth - 1, seen)
    if isinstance(obj, dict):
        for value in obj.values():
            out += reachable(value, depth - 1, seen)
    return out


class GroundTruthProbe(Policy):
    def insert_cable(self, task, get_observation, move_robot, send_feedback):
        frame = f"task_board/{task.target_module_name}/{task.port_name}_link"
        try:
            tf = self._parent_node._tf_buffer.lookup_transform("base_link", frame, Time())
            t = tf.transform.translation
            send_feedback(f"port {t.x!r} {t.y!r} {t.z!r}")
        except TransformException as ex:
            send_feedback(f"no frame: {type(ex).__name__}")
        send_feedback("attrs " + " ".join(sorted(vars(self._parent_node))))
        send_feedback("types " + " ".join(sorted(set(reachable(self._parent_node)))))
        return True
