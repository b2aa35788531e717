# Built-in Universal Robots UR5e (see README.md for where every number came from).
urdf: ur5e.urdf
spheres: spheres.yml
subsets: subsets.yml
ee_link: tool0
locked_joints: {}
# Named joint configurations (menagerie-style keyframes; Robot.pose(name) -> q [6]), one value
# per joint of q (shoulder_pan .. wrist_3), radians; where each comes from: README.md, "Poses".
poses:
  home: [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
