<?xml version="1.0" encoding="UTF-8"?>
<!-- Kestrel's default Cyclone DDS configuration: the loopback interface only, no multicast,
     discovery by unicast to this machine's participants (indices 0-31 on each domain). The DDS
     nodes use it, compiled in, unless a node's `config` or CYCLONEDDS_URI names another. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>31</MaxAutoParticipantIndex>
      <Peers>
        <Peer Address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
