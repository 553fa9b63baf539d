<?xml version="1.0" encoding="UTF-8"?>
<!-- Kestrel's default Cyclone DDS configuration: the loopback interface only, no multicast,
     discovery by unicast to this machine's participants (indices 0-31 on each domain). The DDS
     nodes use it, compiled in, unless a node's `config` or CYCLONEDDS_URI names another.
     Loopback carries datagrams of 64 kB, so a sample of up to 62 kB goes whole: Cyclone DDS's
     defaults (fragments of 1344 bytes, messages of 14720) cut a 25 kB image into 19 fragments
     for the reader to put back together (README, "Drone and ground over DDS", has both
     configurations' figures). Not for a real network: there a 64 kB datagram is cut into IP
     fragments, and one lost fragment loses all of it. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <MaxMessageSize>65500B</MaxMessageSize>
      <FragmentSize>62000B</FragmentSize>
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
