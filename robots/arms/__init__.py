"""Arms as data: what an arm is beyond its kinematic tree (:mod:`robots.arms.spec`), arms loaded from a
URDF + SRDF and a data file (:mod:`robots.arms.description`), their meshes as boxes
(:mod:`robots.arms.hulls`) and how their joints sense effort (:mod:`robots.arms.springs`)."""
