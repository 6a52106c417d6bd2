%YAML:1.0
# slamopt preset TUM3: the values of ORB-SLAM2's Examples/RGB-D/TUM3.yaml (TUM freiburg3 camera, undistorted images)
# (raulmur/ORB_SLAM2). Embedded in the slamopt binary; used when a dataset folder has no
# settings.yaml and no --settings FILE is given.

Camera.fx: 535.4
Camera.fy: 539.2
Camera.cx: 320.1
Camera.cy: 247.6

Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0

Camera.width: 640
Camera.height: 480
Camera.fps: 30.0
Camera.bf: 40.0
Camera.RGB: 1
ThDepth: 40.0
DepthMapFactor: 5000.0

ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
