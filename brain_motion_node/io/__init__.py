"""Bag and CDR input/output to the bag contract (docs/bag_contract.md).

``cdr`` (the message codecs the node and evaluate share), ``msgdefs`` (the message
definitions written into bags), ``bags`` (MCAP and rosbag2 reading and writing, bag
discovery), ``fastread`` / ``fastwrite`` (the bulk paths of evaluate). No rclpy here.
"""
