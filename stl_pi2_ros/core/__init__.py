"""The method, without ROS.

STL robustness, funnels, base laws, dynamics, costs, rollouts and PI^2 (central and per robot).
"""
