# Landmark.msg
uint8 POINT=0
uint8 LINE=1
uint8 POLYLINE=2
uint8 kind
string subtype                  # pole | dashed | arrow | stop | solid | …
geometry_msgs/Point[] points    # in the sensor frame (SRF), metres; z ignored
float64[] covariance            # 4 values per point, row-major 2x2, m^2; empty = use the error model
float64 length
float64 width
float64 diameter
float64 height
