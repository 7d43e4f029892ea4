/* Helpers of sdtrack's software-in-the-loop run (not part of the generated law). */
#include <stddef.h>

#include "sdtrack_law.h"

size_t sdtrack_sil_state_size(void);
size_t sdtrack_sil_overflows_offset(void);

size_t sdtrack_sil_state_size(void)
{
    return sizeof(sdtrack_state);
}

size_t sdtrack_sil_overflows_offset(void)
{
#if SDTRACK_FIXED_POINT
    return offsetof(sdtrack_state, overflows);
#else
    return 0;
#endif
}
