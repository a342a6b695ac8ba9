"""Data package: the SUMO road networks of the toolkit.

It holds the plain-XML sources (``*.nod.xml``, ``*.edg.xml``), the committed,
generated networks (``*.net.xml``) and a README on how to rebuild them.  The
files ship inside the wheel as package data; code reads them through
``importlib.resources.files("sumo_nets")`` (see ``cosim.network.NET_DIR``),
never through a path relative to the source checkout.
"""
