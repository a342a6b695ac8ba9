<?xml version="1.0" encoding="UTF-8"?>
<!-- One three-lane edge "road" (lanes "road_0" rightmost .. "road_2"), 5000 m long, speed limit 36.12 m/s (130.03 km/h,
     so that 130 km/h = 36.111 m/s fits; 36.11 m/s would be 129.996 km/h).
     Rebuild the networks with `python -m cosim.network` (see README.md). -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="road" from="start" to="end" priority="1" numLanes="3" speed="36.12"/>
</edges>
