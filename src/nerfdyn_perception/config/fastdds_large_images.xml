<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for camera-sized images between processes on one machine.

  Use it in every process of the graph (drivers or sim_node, mask_node, model_node, ...):
      export FASTRTPS_DEFAULT_PROFILES_FILE=<install>/share/nerfdyn_perception/config/fastdds_large_images.xml

  Why: Fast DDS's default shared-memory segment is 512 KiB per participant. A 640x480 rgb8 image is 900 KiB,
  so with the defaults only about one image per burst gets through and best-effort readers silently lose
  the rest (measured: 4 cameras x 30 Hz, 640x480 -> 25-90 % of the frames of cameras 1-3 lost, with the
  builtin SHM, LARGE_DATA or UDP-with-4-MiB-buffers transports alike). A 32 MiB segment holds the
  sensor-data queues of four cameras (4 x 5 x 900 KiB); with it no frame was lost.
  UDPv4 stays for discovery and for peers on other hosts.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>nerfdyn_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>nerfdyn_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="nerfdyn_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>nerfdyn_shm</transport_id>
        <transport_id>nerfdyn_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
