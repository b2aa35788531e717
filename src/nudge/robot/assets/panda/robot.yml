# Built-in Franka Emika Panda (see README.md for where every number came from).
urdf: panda.urdf
spheres: spheres.yml
subsets: subsets.yml
ee_link: panda_hand_tcp
# The fingers are held open (0.04 m each); the arm is the 7 joints panda_joint1..7.
locked_joints:
  panda_finger_joint1: 0.04
# Named joint configurations (menagerie-style keyframes; Robot.pose(name) -> q [7]), one value
# per joint of q (panda_joint1..7), radians; where each comes from: README.md, "Poses".
poses:
  ready: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.78]
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
