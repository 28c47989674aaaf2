"""dmpc on ROS 2: robots that speak ROS 2 (odometry in, ``cmd_vel`` out), without a ROS installation.

DDS through the ``cyclonedds`` package, ROS 2 message encoding, type hashes and
bags through ``rosbags`` (the ``ros2`` extra).  Importing this package imports
neither: the modules that need them do.

- :mod:`dmpc.ros2.wire`: the :class:`~dmpc.ros2.wire.Wire` contract (topics, QoS);
- :mod:`dmpc.ros2.msgs`: the ROS 2 message types and dmpc's own ``dmpc_msgs``;
- :mod:`dmpc.ros2.dds`: the Cyclone DDS wire;
- :mod:`dmpc.ros2.transport`, :mod:`dmpc.ros2.plant`: the loop's ``Transport`` and ``Plant`` on ROS 2 topics;
- :mod:`dmpc.ros2.robot`: a simulated robot that speaks ROS 2 as a real base does;
- :mod:`dmpc.ros2.recorder`, :mod:`dmpc.ros2.bag`: the recorder and rosbag2 files.
"""
