"""dmpc on ROS 2: robots that speak ROS 2 (odometry in, ``cmd_vel`` out), without a ROS installation.

DDS through the ``cyclonedds`` package, ROS 2 message encoding, type hashes and
bags through ``rosbags`` (the ``ros2`` extra).  Importing this package imports
neither: the modules that need them do.

- :mod:`dmpc.ros2.wire`: the :class:`~dmpc.ros2.wire.Wire` contract (topics, QoS);
- :mod:`dmpc.ros2.msgs`: the ROS 2 message types and dmpc's own ``dmpc_msgs``;
- :mod:`dmpc.ros2.dds`, :mod:`dmpc.ros2.discovery`: the Cyclone DDS wire and its discovery settings;
- :mod:`dmpc.ros2.zenoh_wire`, :mod:`dmpc.ros2.zenoh_format`: the Zenoh routes (``rmw_zenoh``, the bridge);
- :mod:`dmpc.ros2.fleet`: the ``[ros2]`` part of a fleet file;
- :mod:`dmpc.ros2.transport`, :mod:`dmpc.ros2.plant`: the loop's ``Transport`` and ``Plant`` on ROS 2 topics
  (with :mod:`dmpc.ros2.odometry`, the clock rule, and :mod:`dmpc.ros2.body`, the robot kinds);
- :mod:`dmpc.ros2.member`: an agent's or the leader's process; :mod:`dmpc.ros2.robot`: a simulated base;
- :mod:`dmpc.ros2.recorder`, :mod:`dmpc.ros2.assemble`, :mod:`dmpc.ros2.bag`, :mod:`dmpc.ros2.bagresult`: the
  recorder, rosbag2 files, and bags turned into results (``dmpc.load(bag, fleet=...)``);
- :mod:`dmpc.ros2.launch`, :mod:`dmpc.ros2.commands`: ``dmpc ros2 up`` and the other commands.
"""
