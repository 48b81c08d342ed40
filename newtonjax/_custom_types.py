"""Array shape aliases used across newtonjax (jaxtyping)."""

from jaxtyping import Array, Bool, Float, Int

Scalar = Float[Array, ""]
Vec3 = Float[Array, "3"]
Quat = Float[Array, "4"]
Mat3 = Float[Array, "3 3"]
BodyVec = Float[Array, "n_bodies 3"]
BodyQuat = Float[Array, "n_bodies 4"]

__all__ = ["Array", "Bool", "Float", "Int", "Scalar", "Vec3", "Quat", "Mat3", "BodyVec", "BodyQuat"]
