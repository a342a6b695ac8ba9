<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T15:42:08.738389+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="multilane.nod.xml"/>
        <edge-files value="multilane.edg.xml"/>
    </input>

    <output>
        <output-file value="multilane.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-internal-links value="true"/>
        <no-turnarounds value="true"/>
    </junctions>

    <report>
        <xml-validation value="local"/>
    </report>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,5000.00,0.00" origBoundary="0.00,0.00,5000.00,0.00" projParameter="!"/>

    <edge id="road" from="start" to="end" priority="1">
        <lane id="road_0" index="0" speed="36.12" length="5000.00" shape="0.00,-8.00 5000.00,-8.00"/>
        <lane id="road_1" index="1" speed="36.12" length="5000.00" shape="0.00,-4.80 5000.00,-4.80"/>
        <lane id="road_2" index="2" speed="36.12" length="5000.00" shape="0.00,-1.60 5000.00,-1.60"/>
    </edge>

    <junction id="end" type="dead_end" x="5000.00" y="0.00" incLanes="road_0 road_1 road_2" intLanes="" shape="5000.00,-9.60 5000.00,0.00"/>
    <junction id="start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-9.60"/>

</net>
