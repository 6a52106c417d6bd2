%YAML:1.0
# slamopt preset KITTI04-12: the values of ORB-SLAM2's Examples/Stereo/KITTI04-12.yaml
# (raulmur/ORB_SLAM2). Embedded in the slamopt binary; used when a dataset folder has no
# settings.yaml and no --settings FILE is given.

Camera.fx: 707.0912
Camera.fy: 707.0912
Camera.cx: 601.8873
Camera.cy: 183.1104

Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0

Camera.width: 1241
Camera.height: 376
Camera.fps: 10.0
Camera.bf: 379.8145
Camera.RGB: 1
ThDepth: 40.0

ORBextractor.nFeatures: 2000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 12
ORBextractor.minThFAST: 7
