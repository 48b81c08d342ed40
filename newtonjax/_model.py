"""The model: topology (static) and physical parameters (array leaves), built once from a spec."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float
from ._spec import JOINT_DOF, ModelSpec, ShapeSpec
from ._terrain import Terrain, build_terrain, contact_features, sphere_pairs

# Which of a joint's six wrench components (force basis 0-2, torque basis 3-5) are free,
# i.e. actuation; the rest are constraint components, one per kinematic row.
FREE_COMPONENTS = {
    "spherical": (3, 4, 5),
    "revolute": (5,),
    "universal": (4, 5),
    "prismatic": (2,),
    "fixed": (),
}
# Torque basis per kind, as indices into the candidates (x_p, y_p, z_p, k, y_c), where
# x_p, y_p, z_p are the parent's joint-frame axes, y_c the child's, k = x_p x y_c normalised.
TORQUE_BASIS = {
    "spherical": (0, 1, 2),
    "revolute": (1, 2, 0),
    "universal": (3, 0, 4),
    "prismatic": (0, 1, 2),
    "fixed": (0, 1, 2),
}
FORCE_BASIS = {
    "spherical": (0, 1, 2),
    "revolute": (0, 1, 2),
    "universal": (0, 1, 2),
    "prismatic": (1, 2, 0),
    "fixed": (0, 1, 2),
}
# Orientation rows: dot-product constraints u_p . v_c = 0 between parent axis u and child
# axis v of the joint frames (axis indices 0=x, 1=y, 2=z).
DOT_ROWS = {
    "spherical": (),
    "revolute": ((0, 1), (0, 2)),
    "universal": ((0, 1),),
    "prismatic": ((0, 1), (1, 2), (2, 0)),
    "fixed": ((0, 1), (1, 2), (2, 0)),
}
# Translation rows: anchor points coincide (3 rows), or for prismatic the child's anchor
# stays on the parent's x axis (rows b . d = 0 for b = y_p, z_p).
POINT_KINDS = ("spherical", "revolute", "universal", "fixed")
LINE_ROWS = {"prismatic": (1, 2)}


def _frame_from_axes(kind: str, axes) -> np.ndarray:
    """World rotation whose x axis is the joint axis (and y the universal's second)."""
    if len(axes) == 0:
        return np.eye(3)
    x = np.asarray(axes[0], float)
    x = x / np.linalg.norm(x)
    if len(axes) > 1:
        y = np.asarray(axes[1], float)
        y = y - x * (x @ y)
        y = y / np.linalg.norm(y)
    else:
        helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        y = np.cross(helper, x)
        y = y / np.linalg.norm(y)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def _matrix_to_quat_np(m) -> np.ndarray:
    """wxyz quaternion of a rotation matrix (Shepperd's method, stable for any angle)."""
    tr = np.trace(m)
    i = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if i == 0:
        w = 0.5 * np.sqrt(1 + tr)
        q = [w, (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)]
    else:
        a, b, c = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][i - 1]
        s = 0.5 * np.sqrt(1 + m[a, a] - m[b, b] - m[c, c])
        q = [0.0] * 4
        q[0] = (m[c, b] - m[b, c]) / (4 * s)
        q[1 + a] = s
        q[1 + b] = (m[b, a] + m[a, b]) / (4 * s)
        q[1 + c] = (m[c, a] + m[a, c]) / (4 * s)
    q = np.array(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)


def _quat_to_matrix_np(q) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class Model(eqx.Module):
    """A built model. Structure is static; every physical parameter is an array leaf.

    Bodies are indexed 0..n_bodies-1; index n_bodies stands for the world in joint and
    spring tables (a body at rest at the origin).
    """

    name: str = eqx.field(static=True)
    body_names: tuple[str, ...] = eqx.field(static=True)
    joint_names: tuple[str, ...] = eqx.field(static=True)
    joint_kinds: tuple[str, ...] = eqx.field(static=True)
    joint_parent: tuple[int, ...] = eqx.field(static=True)
    joint_child: tuple[int, ...] = eqx.field(static=True)
    joint_actuated: tuple[bool, ...] = eqx.field(static=True)
    spring_names: tuple[str, ...] = eqx.field(static=True)
    spring_bodies: tuple[tuple[int, int], ...] = eqx.field(static=True)
    shapes: tuple[ShapeSpec | None, ...] = eqx.field(static=True)
    contact_body: tuple[int, ...] = eqx.field(static=True)  # body of each feature (terrain slot)
    contact_pairs: tuple[tuple[int, int], ...] = eqx.field(static=True)  # sphere features that may touch
    edge_body: tuple[int, ...] = eqx.field(static=True)  # box body of each terrain-edge slot
    edge_end: tuple[int, ...] = eqx.field(static=True)  # 0/1: slot at the low/high end of the box's span

    mass: Float[Array, " n_bodies"]
    inertia: Float[Array, "n_bodies 3 3"]
    gravity: Float[Array, "3"]
    baumgarte_time: Float[Array, ""]
    anchor_parent: Float[Array, "n_joints 3"]  # parent body coordinates
    anchor_child: Float[Array, "n_joints 3"]
    frame_parent: Float[Array, "n_joints 3 3"]  # joint frame axes (columns) in parent coords
    frame_child: Float[Array, "n_joints 3 3"]
    frame_parent_quat: Float[Array, "n_joints 4"]
    frame_child_quat: Float[Array, "n_joints 4"]
    joint_stiffness: Float[Array, "n_joints 3"]  # per degree of freedom (padded)
    joint_damping: Float[Array, "n_joints 3"]
    joint_rest: Float[Array, "n_joints 3"]
    spring_point_a: Float[Array, "n_springs 3"]
    spring_point_b: Float[Array, "n_springs 3"]
    spring_stiffness: Float[Array, " n_springs"]
    spring_damping: Float[Array, " n_springs"]
    spring_rest: Float[Array, " n_springs"]
    init_pos: Float[Array, "n_bodies 3"]
    init_quat: Float[Array, "n_bodies 4"]
    init_vel: Float[Array, "n_bodies 3"]
    init_omega: Float[Array, "n_bodies 3"]
    contact_local: Float[Array, "n_contacts 3"]  # feature centre, body coordinates
    contact_radius: Float[Array, " n_contacts"]
    contact_friction: Float[Array, " n_contacts"]  # NaN: the surface's
    contact_restitution: Float[Array, " n_contacts"]
    terrain: Terrain
    edge_p0: Float[Array, "n_edges 3"]  # terrain box top edges (world), against body box faces
    edge_p1: Float[Array, "n_edges 3"]
    edge_half: Float[Array, "n_edges 3"]  # half extents of the body's box
    edge_friction: Float[Array, " n_edges"]
    edge_restitution: Float[Array, " n_edges"]
    touchdown: str = eqx.field(static=True, default="finish")  # `ModelSpec.touchdown`

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_contacts(self) -> int:
        """Contact slots: one per feature against the terrain, one per sphere pair, and two
        per terrain-box top edge and box-shaped body (the edge against the body's faces)."""
        return len(self.contact_body) + len(self.contact_pairs) + len(self.edge_body)

    @property
    def contact_bodies(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """Per slot, the body the force acts on and the other side (n_bodies: the world)."""
        fb = self.contact_body
        a = fb + tuple(fb[i] for i, _ in self.contact_pairs) + self.edge_body
        world = self.n_bodies
        b = (world,) * len(fb) + tuple(fb[j] for _, j in self.contact_pairs) + (world,) * len(self.edge_body)
        return a, b

    @property
    def n_dof(self) -> int:
        """Degrees of freedom of the joints (a free body adds its own six, not counted)."""
        return sum(JOINT_DOF[k] for k in self.joint_kinds)

    @property
    def free_components(self) -> tuple[int, ...]:
        """Global indices (into the 6 n_joints wrench components) of the actuation components."""
        return tuple(
            6 * j + c for j, k in enumerate(self.joint_kinds) for c in FREE_COMPONENTS[k]
        )

    @property
    def free_component_joint(self) -> tuple[int, ...]:
        return tuple(j for j, k in enumerate(self.joint_kinds) for _ in FREE_COMPONENTS[k])

    @property
    def free_component_dof(self) -> tuple[int, ...]:
        return tuple(i for k in self.joint_kinds for i in range(len(FREE_COMPONENTS[k])))

    @property
    def n_joint_rows(self) -> int:
        return 6 * self.n_joints - self.n_dof

    @property
    def unjointed(self) -> tuple[bool, ...]:
        """Per body: True if it takes part in no joint (a free body)."""
        used = set(self.joint_parent) | set(self.joint_child)
        return tuple(i not in used for i in range(self.n_bodies))

    @property
    def total_mass(self):
        return jnp.sum(self.mass)

    def body_index(self, name: str) -> int:
        """Index of a body by name (ValueError listing the bodies if unknown)."""
        if name not in self.body_names:
            raise ValueError(f"model '{self.name}' has no body '{name}'; bodies: {list(self.body_names)}")
        return self.body_names.index(name)

    def joint_index(self, name: str) -> int:
        """Index of a joint by name (ValueError listing the joints if unknown)."""
        if name not in self.joint_names:
            raise ValueError(f"model '{self.name}' has no joint '{name}'; joints: {list(self.joint_names)}")
        return self.joint_names.index(name)


def _terrain_edges(spec: ModelSpec):
    """Top edges of terrain boxes paired with box-shaped contact bodies.

    A box sliding off a table must pivot on the table's edge, which touches the box's
    face, not one of its corners (the paper's Figure 2): corner features cannot see that.
    Each (edge, body) pair takes two slots, at the two ends of the part of the edge that
    the box spans (a line contact is carried at both its ends, as two corners would).
    """
    rows = []
    boxes = [t for t in spec.terrain if t.kind == "box"]
    for bi, body in enumerate(spec.bodies):
        if body.contact != "shape" or body.shape is None or body.shape.kind != "box":
            continue
        half = np.asarray(body.shape.size, float) / 2
        for t in boxes:
            c, h = np.asarray(t.center, float), np.asarray(t.size, float) / 2
            top = c[2] + h[2]
            corners = [np.array([c[0] + sx * h[0], c[1] + sy * h[1], top]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            mu = t.friction if body.friction is None else min(body.friction, t.friction)
            e = t.restitution if body.restitution is None else body.restitution
            for k in range(4):
                for end in (0, 1):
                    rows.append((bi, corners[k], corners[(k + 1) % 4], half, mu, e, end))
    return rows


def build_model(spec: ModelSpec) -> Model:
    """Turn a validated `ModelSpec` into a `Model`.

    **Arguments:**
    - `spec`: the model description (from `load_model_spec` or built in Python).

    **Returns:** the `Model`, with joint frames and anchors expressed in body coordinates.
    """
    names = tuple(b.name for b in spec.bodies)
    index = {n: i for i, n in enumerate(names)}
    world = len(names)
    idx = lambda n: world if n == "world" else index[n]  # noqa: E731

    pos0 = np.array([b.position for b in spec.bodies], float).reshape(-1, 3)
    quat0 = np.array([np.asarray(b.orientation, float) / np.linalg.norm(b.orientation) for b in spec.bodies]).reshape(-1, 4)
    rot0 = [_quat_to_matrix_np(q) for q in quat0] + [np.eye(3)]
    posw = np.concatenate([pos0, np.zeros((1, 3))])

    ap, ac, fp, fc, k, c, r = [], [], [], [], [], [], []
    for j in spec.joints:
        p, ch = idx(j.parent), idx(j.child)
        frame = _frame_from_axes(j.kind, j.axes)
        anchor = np.asarray(j.anchor, float)
        ap.append(rot0[p].T @ (anchor - posw[p]))
        ac.append(rot0[ch].T @ (anchor - posw[ch]))
        fp.append(rot0[p].T @ frame)
        fc.append(rot0[ch].T @ frame)
        d = JOINT_DOF[j.kind]
        pad = lambda vals, default: list(vals) + [default] * (3 - len(vals)) if len(vals) else [default] * 3  # noqa: E731
        k.append(pad(j.stiffness[:d], 0.0))
        c.append(pad(j.damping[:d], 0.0))
        r.append(pad(j.rest[:d], 0.0))

    nj = len(spec.joints)
    arr = lambda a, shape: jnp.asarray(np.array(a, float).reshape(shape))  # noqa: E731
    springs = spec.springs
    feats = contact_features(spec)
    edges = _terrain_edges(spec)
    return Model(
        name=spec.name,
        body_names=names,
        joint_names=tuple(j.name for j in spec.joints),
        joint_kinds=tuple(j.kind for j in spec.joints),
        joint_parent=tuple(idx(j.parent) for j in spec.joints),
        joint_child=tuple(idx(j.child) for j in spec.joints),
        joint_actuated=tuple(bool(j.actuated) for j in spec.joints),
        spring_names=tuple(s.name for s in springs),
        spring_bodies=tuple((idx(s.body_a), idx(s.body_b)) for s in springs),
        shapes=tuple(b.shape for b in spec.bodies),
        mass=arr([b.mass for b in spec.bodies], (-1,)),
        inertia=arr([b.inertia for b in spec.bodies], (-1, 3, 3)),
        gravity=arr(spec.gravity, (3,)),
        baumgarte_time=jnp.asarray(float(spec.baumgarte_time)),
        anchor_parent=arr(ap, (nj, 3)),
        anchor_child=arr(ac, (nj, 3)),
        frame_parent=arr(fp, (nj, 3, 3)),
        frame_child=arr(fc, (nj, 3, 3)),
        frame_parent_quat=arr([_matrix_to_quat_np(m) for m in fp], (nj, 4)),
        frame_child_quat=arr([_matrix_to_quat_np(m) for m in fc], (nj, 4)),
        joint_stiffness=arr(k, (nj, 3)),
        joint_damping=arr(c, (nj, 3)),
        joint_rest=arr(r, (nj, 3)),
        spring_point_a=arr([s.point_a for s in springs], (len(springs), 3)),
        spring_point_b=arr([s.point_b for s in springs], (len(springs), 3)),
        spring_stiffness=arr([s.stiffness for s in springs], (-1,)),
        spring_damping=arr([s.damping for s in springs], (-1,)),
        spring_rest=arr([s.rest_length for s in springs], (-1,)),
        init_pos=arr(pos0, (-1, 3)),
        init_quat=arr(quat0, (-1, 4)),
        init_vel=arr([b.velocity for b in spec.bodies], (-1, 3)),
        init_omega=arr([b.angular_velocity for b in spec.bodies], (-1, 3)),
        contact_body=tuple(int(b) for b in feats.body),
        contact_pairs=tuple((int(i), int(j)) for i, j in sphere_pairs(spec, feats)),
        contact_local=arr(feats.local, (-1, 3)),
        contact_radius=arr(feats.radius, (-1,)),
        contact_friction=arr(feats.friction, (-1,)),
        contact_restitution=arr(feats.restitution, (-1,)),
        terrain=build_terrain(spec.terrain),
        edge_body=tuple(r[0] for r in edges),
        edge_end=tuple(r[6] for r in edges),
        edge_p0=arr([r[1] for r in edges], (-1, 3)),
        edge_p1=arr([r[2] for r in edges], (-1, 3)),
        edge_half=arr([r[3] for r in edges], (-1, 3)),
        edge_friction=arr([r[4] for r in edges], (-1,)),
        edge_restitution=arr([r[5] for r in edges], (-1,)),
        touchdown=spec.touchdown,
    )
