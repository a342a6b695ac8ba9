<?xml version="1.0" encoding="UTF-8"?>
<!-- One single-lane edge "road" (lane "road_0"), 3000 m long, speed limit 69.45 m/s (250.02 km/h: just above the
     250 km/h the scenario schema allows the ego, so a 180 km/h motorway AEB test fits).
     Rebuild the network with `python -m cosim.network` (see README.md). -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="road" from="start" to="end" priority="1" numLanes="1" speed="69.45"/>
</edges>
