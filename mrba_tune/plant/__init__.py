"""What is controlled: the robot base, the passive arm, the wheel drive and the one plant that
combines them; the settings file.
"""
