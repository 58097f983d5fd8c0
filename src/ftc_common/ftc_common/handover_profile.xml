<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="ftc_handover" is_default_profile="true">
    <rtps>
      <propertiesPolicy>
        <properties>
          <property><name>fastdds.ignore_local_endpoints</name><value>true</value></property>
        </properties>
      </propertiesPolicy>
    </rtps>
  </participant>
</profiles>
