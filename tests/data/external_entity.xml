<?xml version="1.0"?>
<!DOCTYPE commonRoad [
 <!ENTITY ext SYSTEM "file:///etc/passwd">
]>
<commonRoad timeStepSize="0.1" commonRoadVersion="2020a" benchmarkID="ZAM_Ext-1_1_T-1">&ext;</commonRoad>
