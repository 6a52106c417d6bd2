%YAML:1.0
# slamopt preset TUM2: the values of ORB-SLAM2's Examples/RGB-D/TUM2.yaml (TUM freiburg2 camera)
# (raulmur/ORB_SLAM2). Embedded in the slamopt binary; used when a dataset folder has no
# settings.yaml and no --settings FILE is given.

Camera.fx: 520.908620
Camera.fy: 521.007327
Camera.cx: 325.141442
Camera.cy: 249.701764

Camera.k1: 0.231222
Camera.k2: -0.784899
Camera.p1: -0.003257
Camera.p2: -0.000105
Camera.k3: 0.917205

Camera.width: 640
Camera.height: 480
Camera.fps: 30.0
Camera.bf: 40.0
Camera.RGB: 1
ThDepth: 40.0
DepthMapFactor: 5208.0

ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
