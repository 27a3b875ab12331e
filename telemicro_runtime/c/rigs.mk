# Hardware rig backends (included by the generated Makefile, see telemicro_runtime/codegen.py):
#   udp     tm_rig_udp.c + tm_packet.c (crc32 from zlib)          docs/rig_protocol.md
#   comedi  tm_rig_comedi.c, with comedilib when its header is installed (Debian libcomedi-dev);
#           without it `--rig comedi` says how to install it.
# The rig simulator tm_rig_sim_udp is linked by `telemicro-runtime rig-sim` (rigsim.py) from the
# objects built here.
RT_SRC += runtime/tm_packet.c runtime/tm_rig_udp.c runtime/tm_rig_comedi.c
CFLAGS += -DTM_HW_RIGS=1
LDLIBS += -lz
ifneq ($(wildcard /usr/include/comedilib.h),)
CFLAGS += -DTM_HAVE_COMEDI=1
LDLIBS += -lcomedi
endif
