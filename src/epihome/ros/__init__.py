"""ROS 2 interoperability through Cyclone DDS, with no ROS install.

:mod:`epihome.ros.msgs` holds the message types (CDR-compatible with ROS 2), the name
mangling and time conversions; :mod:`epihome.ros.dds` the participant, QoS and remapping;
:mod:`epihome.ros.images` the image conversions. Nothing is imported here, so that
``import epihome.ros`` stays cheap.
"""
