# systemd/: the unit, udev rules, the service user and the default config.
include(GNUInstallDirs)
install(FILES vodomd.service DESTINATION lib/systemd/system)
install(FILES 99-vodom-cameras.rules DESTINATION lib/udev/rules.d)
install(FILES vodom.sysusers DESTINATION lib/sysusers.d RENAME vodom.conf)
install(FILES vodomd.conf DESTINATION /etc/vodom)
