/* The compiled-in rig backends.  A new backend adds its tm_rig_ops here, nothing else. */
#include <string.h>

#include "tm_rig.h"

#if TM_HAVE_PLANT
extern const tm_rig_ops tm_rig_sim_ops;
#endif
#if TM_HW_RIGS /* tm_rig_udp.c tm_packet.c tm_rig_comedi.c; -lz (+ -lcomedi with TM_HAVE_COMEDI) */
extern const tm_rig_ops tm_rig_udp_ops;
extern const tm_rig_ops tm_rig_comedi_ops;
#endif

const tm_rig_ops *const tm_rig_backends[] = {
#if TM_HAVE_PLANT
    &tm_rig_sim_ops,
#endif
#if TM_HW_RIGS
    &tm_rig_udp_ops,
    &tm_rig_comedi_ops,
#endif
    NULL,
};

const tm_rig_ops *tm_rig_find(const char *name)
{
    for (size_t i = 0; tm_rig_backends[i] != NULL; i++)
        if (strcmp(tm_rig_backends[i]->name, name) == 0)
            return tm_rig_backends[i];
    return NULL;
}
