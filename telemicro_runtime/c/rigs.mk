# Hardware rig backends (included by the generated Makefile, see telemicro_runtime/codegen.py):
#   udp     tm_rig_udp.c + tm_packet.c (crc32 from zlib) + tm_packet_auth.c (HMAC, libcrypto)  docs/rig_protocol.md
#   comedi  tm_rig_comedi.c, with comedilib when its header is installed (Debian libcomedi-dev);
#           without it `--rig comedi` says how to install it.
# The rig simulator tm_rig_sim_udp is linked by `telemicro-runtime rig-sim` (rigsim.py) from the
# objects built here.
#   telemetry and tuning: tm_telemetry.c, tm_tuning.c (HMAC-SHA256 from OpenSSL's libcrypto), the
#           hooks of tm_telemetry.h / tm_tuning.h for the loop.
RT_SRC += runtime/tm_packet.c runtime/tm_packet_auth.c runtime/tm_rig_udp.c runtime/tm_rig_comedi.c runtime/tm_telemetry.c runtime/tm_tuning.c
CFLAGS += -DTM_HW_RIGS=1
LDLIBS += -lz -lcrypto
ifneq ($(wildcard /usr/include/comedilib.h),)
CFLAGS += -DTM_HAVE_COMEDI=1
LDLIBS += -lcomedi
endif
