%YAML:1.0
# slamopt preset KITTI00-02: the values of ORB-SLAM2's Examples/Stereo/KITTI00-02.yaml
# (raulmur/ORB_SLAM2). Embedded in the slamopt binary; used when a dataset folder has no
# settings.yaml and no --settings FILE is given.

Camera.fx: 718.856
Camera.fy: 718.856
Camera.cx: 607.1928
Camera.cy: 185.2157

Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0

Camera.width: 1241
Camera.height: 376
Camera.fps: 10.0
Camera.bf: 386.1448
Camera.RGB: 1
ThDepth: 35.0

ORBextractor.nFeatures: 2000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
