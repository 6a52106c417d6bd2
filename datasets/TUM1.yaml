%YAML:1.0
# slamopt preset TUM1: the values of ORB-SLAM2's Examples/RGB-D/TUM1.yaml (TUM freiburg1 camera)
# (raulmur/ORB_SLAM2). Embedded in the slamopt binary; used when a dataset folder has no
# settings.yaml and no --settings FILE is given.

Camera.fx: 517.306408
Camera.fy: 516.469215
Camera.cx: 318.643040
Camera.cy: 255.313989

Camera.k1: 0.262383
Camera.k2: -0.953104
Camera.p1: -0.005358
Camera.p2: 0.002628
Camera.k3: 1.163314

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
