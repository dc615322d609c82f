/* The CiA 402 statusword decoding and controlword walk (see cia402_cdef.h). */
#include "servo_rt.h"

int32_t srt_cia402_state(uint32_t sw)
{
    static const struct { uint32_t mask, value; int32_t state; } pat[] = {
        {0x4F, 0x00, SRT_DS_NOT_READY},
        {0x4F, 0x40, SRT_DS_SWITCH_ON_DISABLED},
        {0x6F, 0x21, SRT_DS_READY_TO_SWITCH_ON},
        {0x6F, 0x23, SRT_DS_SWITCHED_ON},
        {0x6F, 0x27, SRT_DS_OPERATION_ENABLED},
        {0x6F, 0x07, SRT_DS_QUICK_STOP_ACTIVE},
        {0x4F, 0x0F, SRT_DS_FAULT_REACTION},
        {0x4F, 0x08, SRT_DS_FAULT},
    };
    for (unsigned i = 0; i < sizeof pat / sizeof pat[0]; ++i)
        if ((sw & pat[i].mask) == pat[i].value) return pat[i].state;
    return SRT_DS_UNKNOWN;
}

int srt_cia402_controlword(int32_t state, int32_t goal, uint32_t previous, uint32_t *cw)
{
    if (!cw) return SRT_E_ARG;
    if (goal != SRT_DS_OPERATION_ENABLED && goal != SRT_DS_SWITCHED_ON &&
        goal != SRT_DS_READY_TO_SWITCH_ON && goal != SRT_DS_SWITCH_ON_DISABLED)
        return SRT_E_ARG;
    if (state == SRT_DS_FAULT || state == SRT_DS_FAULT_REACTION) {
        const int low_first = state == SRT_DS_FAULT_REACTION || (previous & SRT_CW_FAULT_RESET);
        *cw = low_first ? 0x0000u : SRT_CWV_FAULT_RESET;
    } else if (goal == SRT_DS_SWITCH_ON_DISABLED) {
        *cw = SRT_CWV_DISABLE_VOLTAGE;
    } else if (goal == SRT_DS_READY_TO_SWITCH_ON) {
        *cw = SRT_CWV_SHUTDOWN;
    } else if (state == SRT_DS_SWITCH_ON_DISABLED || state == SRT_DS_NOT_READY ||
               state == SRT_DS_UNKNOWN) {
        *cw = SRT_CWV_SHUTDOWN;
    } else if (state == SRT_DS_QUICK_STOP_ACTIVE) {
        *cw = SRT_CWV_DISABLE_VOLTAGE;
    } else if (goal == SRT_DS_SWITCHED_ON) {
        *cw = SRT_CWV_SWITCH_ON;
    } else {   /* OPERATION_ENABLED */
        *cw = state == SRT_DS_READY_TO_SWITCH_ON ? SRT_CWV_SWITCH_ON : SRT_CWV_ENABLE_OPERATION;
    }
    return SRT_OK;
}
